"""A reusable conformance check for any :class:`~traction.contracts.Plant`.

Modelled on gymnasium's ``env_checker``: it drives a plant through the life cycle and raises
:class:`ConformanceError` on the first broken promise. Run it against every plant (the
simulated one now, the serial one over a pty later).
"""

from __future__ import annotations

import json
import math

from traction.contracts import Command, Event, Measurement, Plant


class ConformanceError(AssertionError):
    pass


def _require(cond: bool, what: str) -> None:
    if not cond:
        raise ConformanceError(what)


def check_plant(plant: Plant, periods: int = 50, time_tol_s: float | None = None) -> None:
    """Check ``plant``'s interface promises; the plant is reset and left at rest.

    ``time_tol_s`` is how far a period's measured time step may stray from ``period_s``
    (default: exact for simulated clocks, to 1e-9 s).
    """
    tol = 1e-9 if time_tol_s is None else time_tol_s
    _require(plant.period_s > 0 and math.isfinite(plant.period_s), "period_s must be > 0")
    m0 = plant.reset(seed=1)
    _require(isinstance(m0, Measurement), "reset() must return a Measurement")
    _require(plant.read() == m0, "read() right after reset() must return that measurement")
    for name in ("Fd_N", "dl_mm", "du_mm", "time_s"):
        _require(math.isfinite(getattr(m0, name)), f"first measurement has non-finite {name}")
    prev = m0
    for k in range(periods):
        plant.write(Command(0.5 if k < periods // 2 else -0.5, 0.1, seq=k))
        m = plant.read()
        _require(plant.read() == m, "read() twice without write() must not change")
        dt = m.time_s - prev.time_s
        _require(abs(dt - plant.period_s) <= tol, f"time advanced by {dt} s, not one period")
        _require(m.seq > prev.seq, "measurement sequence numbers must increase")
        _require(m.cam_frame_id >= prev.cam_frame_id, "camera frame ids must not go back")
        _require(
            not (m.cam_time_s > m.time_s),
            "a camera frame cannot be stamped later than the measurement that carries it",
        )
        prev = m
    events = plant.pop_events()
    _require(all(isinstance(e, Event) for e in events), "pop_events() must return Events")
    _require(plant.pop_events() == [], "pop_events() must drain the queue")
    json.dumps(plant.describe(), default=str)
    # a non-finite command is refused safely: drivers stopped and the fact reported
    plant.write(Command(math.nan, 0.0))
    m = plant.read()
    _require(
        m.u1_applied_mm_s == 0.0 and m.u2_applied_mm_s == 0.0,
        "a NaN command must stop the drivers, not be executed",
    )
    _require(
        any(e.kind == "bad_command" for e in plant.pop_events()),
        "a NaN command must be reported as a bad_command event",
    )
    m1 = plant.reset(seed=1)
    _require(m1.time_s == m0.time_s and m1.seq == m0.seq, "reset() must restart the run")
