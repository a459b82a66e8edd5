"""A library that passes the manifest checks but is not the generated step (missing symbols,
a NULL fingerprint, absurd sizes) is refused with CodegenError, never an AttributeError."""

import hashlib
import json
import shutil
import subprocess

import pytest

from traction.mpc import MPCSettings
from traction.mpc.codegen import (
    DEFAULT_CFLAGS,
    LIBRARY,
    MANIFEST,
    CodegenError,
    GeneratedStep,
    _compile_time_settings,
    fingerprint,
)

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@pytest.fixture(scope="module")
def fp():
    return fingerprint(MPCSettings(), DEFAULT_CFLAGS)


def fake_build(d, source: str) -> None:
    """A folder whose manifest matches MPCSettings() exactly, around a library from
    ``source`` (so every check before loading passes)."""
    d.mkdir()
    (d / "fake.c").write_text(source)
    subprocess.run(
        ["cc", "-shared", "-fPIC", "-o", str(d / LIBRARY), str(d / "fake.c")], check=True
    )
    manifest = {
        "fingerprint": fingerprint(MPCSettings(), DEFAULT_CFLAGS),
        "settings": _compile_time_settings(MPCSettings()),
        "cflags": DEFAULT_CFLAGS,
        "library_sha256": hashlib.sha256((d / LIBRARY).read_bytes()).hexdigest(),
    }
    (d / MANIFEST).write_text(json.dumps(manifest))


def test_a_library_without_the_step_symbols_is_a_codegen_error(tmp_path):
    fake_build(tmp_path / "none", "int something_else(void) { return 1; }\n")
    with pytest.raises(CodegenError, match="does not export"):
        GeneratedStep.load(tmp_path / "none", MPCSettings())


def test_a_library_with_the_right_hash_but_no_step_is_a_codegen_error(tmp_path, fp):
    fake_build(
        tmp_path / "hash_only",
        f'const char *traction_mpc_hash(void) {{ return "{fp}"; }}\n',
    )
    with pytest.raises(CodegenError, match=r"traction_mpc_sizes.*traction_mpc_step"):
        GeneratedStep.load(tmp_path / "hash_only", MPCSettings())


def test_a_null_fingerprint_or_absurd_sizes_are_codegen_errors(tmp_path, fp):
    stubs = (
        "int traction_mpc_step(const double *i, double *o) { return 0; }\n"
        "void traction_mpc_reset(void) {}\n"
        "int traction_mpc_cycle(double *i, double *o, double *c) { return 0; }\n"
    )
    fake_build(
        tmp_path / "null",
        "const char *traction_mpc_hash(void) { return 0; }\n"
        "int traction_mpc_sizes(int *o) { return 0; }\n" + stubs,
    )
    with pytest.raises(CodegenError, match="another fingerprint"):
        GeneratedStep.load(tmp_path / "null", MPCSettings())
    fake_build(
        tmp_path / "sizes",
        f'const char *traction_mpc_hash(void) {{ return "{fp}"; }}\n'
        "int traction_mpc_sizes(int *o) { for (int k = 0; k < 7; k++) o[k] = -1; return 0; }\n"
        + stubs,
    )
    with pytest.raises(CodegenError, match="implausible sizes"):
        GeneratedStep.load(tmp_path / "sizes", MPCSettings())
