"""The objects tests build by hand, built in one place: an estimate, a measurement and a
device's HELLO, each at rest (nothing moving, no force, healthy) unless a field is given.

    estimate(Fg_N=0.2, Fp_N=1.0)           # any Estimate field by name
    measurement(0.25, Fd_N=1.0)            # seq and the camera's frame follow from the time
    hello(v2_max_mm_s=2.0)                 # the simulated bench's HELLO, a field changed
"""

from __future__ import annotations

import math
from typing import Any

from traction.contracts import PERIOD_S, Estimate, Measurement
from traction.plant.serial import protocol as P

CAMERA_HZ = 30.0


def estimate(time_s: float = 0.0, **fields: Any) -> Estimate:
    """An Estimate at rest (every force and travel 0, healthy); ``du_mm`` follows ``ts_mm``
    unless given."""
    base: dict[str, Any] = dict(
        time_s=time_s,
        Fg_N=0.0,
        Fp_N=0.0,
        Fs_N=0.0,
        Fd_N=0.0,
        dp_mm=0.0,
        ds_mm=0.0,
        ts_mm=0.0,
        kt_N_per_mm=0.0,
        ct_N_s_per_mm=0.0,
        camera_age_s=0.0,
        healthy=True,
    )
    base.update(fields)
    base.setdefault("du_mm", base["ts_mm"])
    return Estimate(**base)


def measurement(time_s: float = 0.0, period_s: float = PERIOD_S, **fields: Any) -> Measurement:
    """A Measurement at ``time_s`` on a plant of ``period_s``: its ``seq`` the period's count,
    the newest camera frame the one of a 30 Hz camera (captured 50 ms before it arrived),
    everything else at rest unless given."""
    frame = math.floor(time_s * CAMERA_HZ)
    base: dict[str, Any] = dict(
        time_s=time_s,
        seq=round(time_s / period_s),
        Fd_N=0.0,
        ts_mm=0.0,
        cam_frame_id=frame,
        cam_time_s=frame / CAMERA_HZ - 0.05,
        dl_mm=0.0,
        du_mm=0.0,
    )
    base.update(fields)
    return Measurement(**base)


def hello(**fields: Any) -> P.Hello:
    """The HELLO of a device like the simulated bench (its drivers, travel, spring and gauge),
    with ``fields`` changed."""
    base: dict[str, Any] = dict(
        device_id=1,
        firmware=0x100,
        sensor_rate_hz=1000,
        camera_rate_hz=30,
        flags=0,
        ks_N_per_mm=2.5,
        v1_max_mm_s=25.0,
        v2_max_mm_s=5.0,
        a1_max_mm_s2=400.0,
        a2_max_mm_s2=400.0,
        dl_min_mm=-40.0,
        dl_max_mm=40.0,
        du_min_mm=-5.0,
        du_max_mm=15.0,
        gauge_range_N=20.0,
        watchdog_default_ms=100,
    )
    base.update(fields)
    return P.Hello(**base)
