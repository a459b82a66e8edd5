"""The generated MPC step built on first use into the build cache (``solver = "auto"``, or
``"generated"`` without a ``generated_dir``)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from traction.buildcache import cache_dir
from traction.mpc.codegen import (
    DEFAULT_CFLAGS,
    LIBRARY,
    MANIFEST,
    CodegenError,
    _compiler,
    fingerprint,
    generate,
)


def cached(settings, cflags: str = DEFAULT_CFLAGS) -> Path:
    """The library for ``settings`` in the build cache (:mod:`traction.buildcache`), built
    there on first use: ``solver = "generated"`` without a ``generated_dir``, and
    ``solver = "auto"``. Each build lands in ``mpc-<fingerprint>``, whole or not at all (a
    parallel worker that loses the race keeps the other's)."""
    root = cache_dir()
    final = root / f"mpc-{fingerprint(settings, cflags)[:16]}"
    if (final / MANIFEST).is_file() and (final / LIBRARY).is_file():
        return final
    _compiler()  # no compiler: said before any code is generated (auto asks at every run)
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".building-", dir=root))
    except OSError as exc:
        raise CodegenError(f"cannot build the MPC's step in {root}: {exc}") from exc
    try:
        generate(settings, tmp, cflags)
        try:
            os.rename(tmp, final)
        except OSError:  # another worker built it first
            if not (final / MANIFEST).is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final
