"""Where traction keeps what it compiles on first use (the plant's step, the MPC's step).

``$TRACTION_CACHE``, else ``$XDG_CACHE_HOME/traction``, else ``~/.cache/traction``; each build
in a folder named by the fingerprint of what it was built from, written whole or not at all.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any


def cache_dir() -> Path:
    """The cache's root (not created here)."""
    if os.environ.get("TRACTION_CACHE"):
        return Path(os.environ["TRACTION_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "traction"


class BuildError(RuntimeError):
    """Building or loading compiled code failed (the MPC's ``CodegenError``, the plant's
    ``EngineUnavailable``): one line for the user, never a traceback."""


#: the one engine setting: every part with a compiled form and a Python reference at once
ENGINE_VAR = "TRACTION_ENGINE"
ENGINE_CHOICES = ("auto", "compiled", "python")


def env_asks_for(var: str, choices: tuple[str, ...], reference: str) -> bool:
    """Whether the environment asks for ``reference`` (the Python plant, osqp): the one value
    that is strict there; any other of ``choices`` means "where it can". ``$var`` (one part's
    own) wins unless it is ``auto``; else ``$TRACTION_ENGINE`` (``python``: every part's
    reference; ``compiled`` or ``auto``: compiled where it can be built). A value not among
    the choices is a ValueError naming the variable."""
    value = os.environ.get(var)
    if value:
        if value not in choices:
            raise ValueError(f"{var} = {value!r}: expected one of {choices}")
        if value != "auto":  # auto: no preference of its own
            return value == reference
    value = os.environ.get(ENGINE_VAR) or "auto"
    if value not in ENGINE_CHOICES:
        raise ValueError(f"{ENGINE_VAR} = {value!r}: expected one of {ENGINE_CHOICES}")
    return value == "python"


_warned: set[str] = set()


def warn_once(message: str) -> None:
    """Log a fallback (no compiler, a damaged build) once per process."""
    if message not in _warned:
        _warned.add(message)
        logging.getLogger("traction").warning(message)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build_library(
    prefix: str,
    library: str,
    sources: dict[str, str],
    cflags: str,
    error: type[BuildError],
    what: str,
) -> Path:
    """The path of ``library`` built from ``sources`` (name -> C text) with the system C
    compiler (``$CC``, default ``cc``) in the cache folder ``<prefix>-<fingerprint>``: built
    if missing, rebuilt if it is not what was built (its SHA-256 is kept beside it: a damaged
    library is never loaded, since loading a truncated one kills the process). Written
    atomically (a parallel worker sees all of it or none); a failure is ``error`` in one
    line naming ``what``."""
    cc = shlex.split(os.environ.get("CC", "cc"))
    h = hashlib.sha256(f"{cflags}|{cc}".encode())
    for name, text in sorted(sources.items()):
        h.update(name.encode() + b"\0" + text.encode())
    folder = cache_dir() / f"{prefix}-{h.hexdigest()[:16]}"
    lib, sums = folder / library, folder / (library + ".sha256")
    try:
        if lib.is_file() and sums.is_file() and sums.read_text().strip() == _sha256(lib):
            return lib
    except OSError:
        pass  # unreadable: build it again
    if lib.exists() and sums.exists():
        warn_once(f"the cached library {lib} is not the one built there: rebuilt")
    if shutil.which(cc[0]) is None:
        raise error(f"no C compiler ({cc[0]!r} not found; install gcc or set CC)")
    made = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            for name, text in sources.items():
                (Path(tmp) / name).write_text(text)
            out = Path(tmp) / library
            srcs = sorted(n for n in sources if n.endswith(".c"))
            cmd = [*cc, *shlex.split(cflags), "-o", str(out), *srcs, "-lm"]
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=300)
            if proc.returncode != 0:
                why = proc.stderr.strip()[-800:] or "(no message)"
                raise error(
                    f"building {what} failed (`{' '.join(cmd[:1])}` exit {proc.returncode}): {why}"
                )
            (Path(tmp) / "sum").write_text(_sha256(out) + "\n")
            os.replace(Path(tmp) / "sum", sums)
            os.replace(out, lib)
        if sums.read_text().strip() != _sha256(lib):  # another worker's build in between
            raise error(f"the library in {folder} changed while built")
    except OSError as exc:
        raise error(f"cannot build {what} in {folder}: {exc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise error(f"building {what} timed out") from exc
    finally:
        if made and folder.exists() and not any(folder.iterdir()):
            folder.rmdir()  # a failed first build leaves no empty folder behind
    return lib


_load_lock = threading.Lock()


def load_once(loaded: dict[str, Any], load: Callable[[], Any], error: type[BuildError]) -> Any:
    """``load()``'s library, loaded on the first call and kept in ``loaded`` (the module's
    own dict); a failure (``error``, an OSError, a missing symbol's AttributeError) is kept
    too and raised again at every later call, as ``error``."""
    with _load_lock:
        if "lib" in loaded:
            return loaded["lib"]
        if "error" in loaded:
            raise loaded["error"]
        try:
            lib = load()
        except (OSError, AttributeError, error) as exc:
            err = exc if isinstance(exc, error) else error(str(exc))
            loaded["error"] = err
            raise err from None
        loaded["lib"] = lib
        return lib
