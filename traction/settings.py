"""Validated, frozen settings dataclasses, loadable from TOML.

Every component has one frozen dataclass of settings. Numeric fields are declared with
:func:`param`, which records the allowed range; :func:`validate` (called from each class's
``__post_init__``) rejects NaN, infinities where not allowed, and out-of-range values with a
message naming the class, the field, the value and the range. :func:`from_mapping` builds a
(possibly nested) settings object from a plain mapping such as a parsed TOML table and rejects
unknown keys, so a typo in a config file is an error, not a silently ignored line.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class SettingsError(ValueError):
    """A setting is missing, unknown, of the wrong type or outside its allowed range."""


def param(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
    unit: str = "",
    doc: str = "",
) -> Any:
    """A dataclass field with a validated numeric range.

    ``lo``/``hi`` are inclusive bounds unless ``lo_open``/``hi_open``; ``allow_inf`` admits
    ``+inf`` (used for "no limit", e.g. a slip limit on a bench with no slip).
    """
    meta = {
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "allow_inf": allow_inf,
        "unit": unit,
        "doc": doc,
    }
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("lo") is not None:
        parts.append(f"{'>' if meta['lo_open'] else '>='} {meta['lo']}")
    if meta.get("hi") is not None:
        parts.append(f"{'<' if meta['hi_open'] else '<='} {meta['hi']}")
    text = " and ".join(parts) if parts else "finite"
    if meta.get("unit"):
        text += f" ({meta['unit']})"
    return text


def check_value(owner: str, name: str, value: Any, meta: Mapping[str, Any]) -> None:
    """Check one numeric value against a :func:`param` range; raise :class:`SettingsError`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SettingsError(f"{owner}.{name} = {value!r} must be a number: {_range_text(meta)}")
    v = float(value)
    if math.isnan(v):
        raise SettingsError(f"{owner}.{name} is NaN; allowed: {_range_text(meta)}")
    if math.isinf(v) and not (meta.get("allow_inf") and v > 0):
        raise SettingsError(f"{owner}.{name} = {v} is not finite; allowed: {_range_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad_lo = lo is not None and (v <= lo if meta.get("lo_open") else v < lo)
    bad_hi = hi is not None and not math.isinf(v) and (v >= hi if meta.get("hi_open") else v > hi)
    if bad_lo or bad_hi:
        raise SettingsError(
            f"{owner}.{name} = {value!r} is out of range; allowed: {_range_text(meta)}"
        )


def validate(obj: Any) -> None:
    """Validate every :func:`param` field of a dataclass instance."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        if "lo" in f.metadata:
            v = getattr(obj, f.name)
            if f.type in (int, "int") and (isinstance(v, bool) or not isinstance(v, int)):
                raise SettingsError(f"{owner}.{f.name} = {v!r} must be a whole number")
            check_value(owner, f.name, v, f.metadata)
        elif f.type in (bool, "bool") and not isinstance(getattr(obj, f.name), bool):
            v = getattr(obj, f.name)
            raise SettingsError(f"{owner}.{f.name} = {v!r} must be true or false")


def _coerce(hint: Any, value: Any) -> Any:
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is float and isinstance(value, str) and value.lower() in ("inf", "+inf"):
        return math.inf
    return value


def override(obj: T, data: Mapping[str, Any], where: str = "") -> T:
    """A copy of settings ``obj`` with the values in ``data`` (nested tables recurse).

    Unknown keys raise :class:`SettingsError` naming the key and the known ones; the result
    is validated again.
    """
    cls = type(obj)
    where = where or cls.__name__
    if not isinstance(data, Mapping):
        raise SettingsError(f"{where} must be a table of settings, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(obj)]
    data = _renamed(cls, data, where)
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise SettingsError(f"{where}: unknown setting(s) {unknown}; known: {sorted(names)}")
    hints = typing.get_type_hints(cls)
    changes: dict[str, Any] = {}
    for key, value in data.items():
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = override(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(hints[key], value)
    try:
        return dataclasses.replace(obj, **changes)
    except SettingsError as exc:
        raise SettingsError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise SettingsError(f"{where}: {exc}") from None


def _renamed(cls: type, data: Mapping[str, Any], where: str) -> Mapping[str, Any]:
    """``data`` with a field's old name (a class's ``RENAMED``, old -> new) read as the new
    one, with a ``DeprecationWarning``; both names at once is a :class:`SettingsError`."""
    renamed = getattr(cls, "RENAMED", None)
    if not renamed or not any(k in data for k in renamed):
        return data
    from traction.deprecation import warn_deprecated

    out = dict(data)
    for old, new in renamed.items():
        if old in out:
            if new in out:
                raise SettingsError(f"{where}: {old} is the old name of {new}: give one of them")
            warn_deprecated(
                f"{where}.{old} is now {where}.{new} (the old name works for one release)"
            )
            out[new] = out.pop(old)
    return out


def renamed_fields(renamed: Mapping[str, str]):
    """A settings dataclass's decorator (above ``@dataclass``): fields renamed this release,
    old name -> new. The old name still works, with a ``DeprecationWarning``, for one release:
    in a table (:func:`override`), as a keyword of the constructor, as an attribute, and in a
    pickle made before the rename (whose value would otherwise be lost to the default)."""

    def wrap(cls):
        cls.RENAMED = dict(renamed)
        init = cls.__init__

        def __init__(self, *args: Any, **kw: Any) -> None:
            if any(k in kw for k in renamed):
                kw = dict(_renamed(cls, kw, cls.__name__))
            init(self, *args, **kw)

        def __getattr__(self, name: str) -> Any:  # only for a name not found otherwise
            new = renamed.get(name)
            if new is None:
                raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
            from traction.deprecation import warn_deprecated

            warn_deprecated(f"{type(self).__name__}.{name} is now {new}")
            return getattr(self, new)

        def __setstate__(self, state: Any) -> None:
            if isinstance(state, dict):
                state = dict(state)
                for old, new in renamed.items():
                    if old in state and new not in state:
                        state[new] = state.pop(old)
                self.__dict__.update(state)
            else:  # (dict, slots) from a class with __slots__: not ours
                self.__dict__.update(state[0] or {})

        __init__.__doc__, __init__.__wrapped__ = init.__doc__, init
        cls.__init__, cls.__getattr__, cls.__setstate__ = __init__, __getattr__, __setstate__
        return cls

    return wrap


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Settings ``cls`` built from its defaults overridden by ``data``."""
    return override(cls(), data, where)


#: the largest settings, meta or reference file read (bytes): a lab file is a few kB, a
#: reference CSV of a day at 1 kHz about 30 MB; anything bigger is not one
MAX_FILE_BYTES = 64 * 2**20
#: the deepest nesting of tables a settings or meta file may have (traction's own go 4 deep)
MAX_DEPTH = 32


def read_bounded(path: str | Path, what: str, limit: int = MAX_FILE_BYTES) -> bytes:
    """A regular file's bytes, at most ``limit`` of them; anything else (a device such as
    /dev/zero, a FIFO, a folder, a file beyond the limit) is an ``OSError`` saying so, before
    anything is read without bound."""
    import os
    import stat

    path = Path(path)
    # opened without blocking: a FIFO with no writer would hang a plain open() forever
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f"{what} {path} is not a regular file")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OSError(f"{what} {path} is larger than {limit // 2**20} MB")
    return data


def check_depth(value: Any, where: str, limit: int = MAX_DEPTH) -> None:
    """A ``SettingsError`` if ``value`` nests tables or lists deeper than ``limit``."""
    stack = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, Mapping | list | tuple):
            if d > limit:
                raise SettingsError(f"{where}: nested deeper than {limit} tables or lists")
            items = v.values() if isinstance(v, Mapping) else v
            stack.extend((x, d + 1) for x in items)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error names the file. A file that is not regular, bigger
    than :data:`MAX_FILE_BYTES` or nested deeper than :data:`MAX_DEPTH` is refused."""
    path = Path(path)
    try:
        data = tomllib.loads(read_bounded(path, "the settings file").decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise SettingsError(f"{path}: not a text file (TOML is UTF-8 text)") from None
    except RecursionError:
        raise SettingsError(f"{path}: nested deeper than {MAX_DEPTH} tables or lists") from None
    except OSError as exc:
        raise SettingsError(f"{path}: cannot read settings file: {exc}") from None
    check_depth(data, str(path))
    return data


def load_json(path: str | Path, what: str) -> Any:
    """Parse a JSON file (a run's ``meta.json``) with the same bounds as :func:`load_toml`:
    a ``SettingsError`` naming ``what`` and the file for anything else."""
    import json

    path = Path(path)
    try:
        data = json.loads(read_bounded(path, what))
    except RecursionError:
        raise SettingsError(f"{what} {path}: nested deeper than {MAX_DEPTH} levels") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SettingsError(f"{what} {path} is not valid JSON ({exc})") from None
    except OSError as exc:
        raise SettingsError(f"cannot read {what} {path}: {exc}") from None
    check_depth(data, f"{what} {path}")
    return data


def to_dict(obj: Any) -> dict[str, Any]:
    """Settings as plain, JSON-friendly data (``inf`` becomes the string ``"inf"``)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return clean(dataclasses.asdict(obj))
