"""Whatever a plant or an estimator put in a measurement's or an estimate's numeric fields,
as plain floats and ints (the fields that were not numbers named, for ``sensor_invalid``)."""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

from traction.contracts import Estimate, Measurement, as_real

_MEAS_REALS = (
    "time_s",
    "Fd_N",
    "ts_mm",
    "cam_time_s",
    "dl_mm",
    "du_mm",
    "Fg_ref_N",
    "Fp_ref_N",
    "u1_applied_mm_s",
    "u2_applied_mm_s",
)
_MEAS_WHOLE = {"seq": 0, "cam_frame_id": -1, "flags": 0}
_EST_REALS = (
    "time_s",
    "Fg_N",
    "Fp_N",
    "Fs_N",
    "Fd_N",
    "dp_mm",
    "ds_mm",
    "ts_mm",
    "kt_N_per_mm",
    "ct_N_s_per_mm",
    "camera_age_s",
    "du_mm",
)


#: the largest whole number a sequence, frame id or flags field may hold: 2**53, where a
#: double still counts every integer (the compiled supervisor keeps them as doubles; no
#: device's counter comes near it, a 32-bit one wraps at 4.3e9)
WHOLE_MAX = 2**53


def _whole(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, numbers.Integral):
        w = int(v)
    else:
        f = as_real(v)
        if f is None or not math.isfinite(f) or f != int(f):
            return None
        w = int(f)
    return w if -WHOLE_MAX <= w <= WHOLE_MAX else None


def _reals(obj: Any, names: tuple[str, ...], bad: list[str], prefix: str = "") -> dict:
    """The fields ``names`` of ``obj`` that are not plain floats, as floats (NaN where not
    a number at all; those are added to ``bad``)."""
    fix: dict[str, float] = {}
    for name in names:
        v = getattr(obj, name)
        if type(v) is not float:
            f = as_real(v)
            if f is None:
                bad.append(prefix + name)
            fix[name] = math.nan if f is None else f
    return fix


def sanitize_measurement(m: Measurement) -> tuple[Measurement, list[str]]:
    """A copy whose numeric fields are plain floats and ints, whatever a plant put there: a
    field that is not a number becomes NaN (an int field its neutral value) and is named in
    the list returned."""
    bad: list[str] = []
    fix: dict[str, Any] = _reals(m, _MEAS_REALS, bad)
    for name, neutral in _MEAS_WHOLE.items():
        v = getattr(m, name)
        if type(v) is not int or not -WHOLE_MAX <= v <= WHOLE_MAX:
            w = _whole(v)
            if w is None:
                bad.append(name)
            fix[name] = neutral if w is None else w
    return (dataclasses.replace(m, **fix) if fix else m), bad


def sanitize_estimate(est: Estimate) -> tuple[Estimate, list[str]]:
    """As :func:`sanitize_measurement`, for an estimate (a ``healthy`` that is not a bool is
    False)."""
    bad: list[str] = []
    fix: dict[str, Any] = _reals(est, _EST_REALS, bad, "estimate.")
    if not isinstance(est.healthy, bool):
        bad.append("estimate.healthy")
        fix["healthy"] = False
    return (dataclasses.replace(est, **fix) if fix else est), bad
