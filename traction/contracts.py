"""The contracts every part of traction meets at: what a plant measures and receives, what an
estimator returns, and the Plant, Estimator, Controller and Reference interfaces.

A leaf module: it imports the standard library only, so a test, a notebook or a firmware tool
can use the types without loading CasADi, the simulated plant or the solvers. The
implementations live elsewhere (``traction.plant``, ``traction.estimation``, ``traction.control``,
``traction.mpc``, ``traction.pid_baseline``). Units are in the field names: ``_N`` newtons,
``_mm`` millimetres, ``_mm_s`` mm/s, ``_s`` seconds.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import math
import numbers
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:  # numpy only for the annotations
    import numpy as np


#: The control period (s) when nothing says otherwise. The plant owns a run's period
#: (``Plant.period_s``: the simulated plant's settings, a device's lab file); every part that
#: runs at it (controllers, estimators, the supervisor, the loop) is given it, and a default
#: anywhere in traction is this one value.
PERIOD_S: float = 0.01

#: The run's force limits (N) when nothing narrows them: F_g above it breaks the tissue, F_p
#: above it splits it (SPEC, the paper's tissue tests). The run's limits are the supervisor's
#: settings (``SupervisorSettings.Fg_max_N``/``Fp_max_N``, narrowed by a lab file's
#: ``[supervisor]`` or ``--Fg-max-N``/``--Fp-max-N``); the MPC plans inside them.
FG_MAX_N: float = 1.0
FP_MAX_N: float = 3.0


class Flags(enum.IntFlag):
    """Status bits a device can know about itself (never the hidden truth)."""

    NONE = 0
    GAUGE_SATURATED = 1 << 0  # F_d gauge at the end of its range
    FG_REF_SATURATED = 1 << 1  # pressure sensor at 0 or its 0.6 N ceiling
    FP_REF_SATURATED = 1 << 2  # reference pull gauge at the end of its range
    COMMAND_CLIPPED = 1 << 3  # last command exceeded a speed limit and was clipped
    LOWER_AT_TRAVEL_LIMIT = 1 << 4
    UPPER_AT_TRAVEL_LIMIT = 1 << 5
    BAD_COMMAND = 1 << 6  # last command was not finite; the drivers were stopped
    CAMERA_NO_FRAME = 1 << 7  # no camera frame has ever arrived
    WATCHDOG_TRIPPED = 1 << 8  # the device stopped its drivers: no command in time
    # set by the host (serial plant), never by a device:
    STALE = 1 << 16  # no new sensor frame arrived within the host's timeout
    SEQ_GAP = 1 << 17  # sensor frames were lost before this one


@dataclasses.dataclass(frozen=True)
class Measurement:
    """What the PC receives each control period.

    ``ts_mm`` is the spring deformation of the newest camera frame that has *arrived*
    (30 Hz, with latency); ``cam_time_s`` is that frame's own capture time stamp and
    ``cam_frame_id`` its number. ``Fg_ref_N``/``Fp_ref_N`` are the bench's reference sensors
    (NaN where the set-up has none). ``u*_applied_mm_s`` is the velocity command the drivers
    are executing after the device's own limits.
    """

    time_s: float
    seq: int
    Fd_N: float
    ts_mm: float
    cam_frame_id: int
    cam_time_s: float
    dl_mm: float
    du_mm: float
    Fg_ref_N: float = math.nan
    Fp_ref_N: float = math.nan
    u1_applied_mm_s: float = 0.0
    u2_applied_mm_s: float = 0.0
    flags: int = 0

    @property
    def camera_age_s(self) -> float:
        return self.time_s - self.cam_time_s


def as_real(v: Any) -> float | None:
    """``v`` as a float (NaN and inf included), or None for anything that is not a real
    number (None, a string, a complex, a bool, an int too large for a float)."""
    if type(v) is float:  # the common case, without the ABC check (1 kHz loop)
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return None
    try:
        return float(v)
    except (OverflowError, TypeError, ValueError):
        return None


def _finite_real(v: Any) -> bool:
    if type(v) is float:
        return math.isfinite(v)
    f = as_real(v)
    return f is not None and math.isfinite(f)


@dataclasses.dataclass(frozen=True)
class Command:
    """Driver velocity command: u1 lower (whole instrument), u2 upper (cable), mm/s."""

    u1_mm_s: float
    u2_mm_s: float
    seq: int = 0

    @staticmethod
    def hold(seq: int = 0) -> Command:
        return Command(0.0, 0.0, seq)

    def is_finite(self) -> bool:
        """Both velocities finite real numbers (an array, a string, a complex, a bool or an
        int too large for a float is not: never an exception)."""
        return _finite_real(self.u1_mm_s) and _finite_real(self.u2_mm_s)


@dataclasses.dataclass(frozen=True)
class Event:
    """Something worth a line in the run log: a clipped command, a slip, a travel stop."""

    time_s: float
    source: str
    kind: str
    message: str
    data: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Truth:
    """The simulated plant's hidden state: what a real bench can only estimate.

    ``Fd_N`` is the cable force at the jaws (F_j; the gauge at the proximal end reads it
    through the sheath's friction); ``dl_mm``/``du_mm`` are the drivers' outputs (past their
    backlash), ``vl_mm_s``/``vu_mm_s`` their motors' velocities."""

    time_s: float
    Fg_N: float
    Fp_N: float
    Fd_N: float
    Fs_N: float
    ts_mm: float
    dp_mm: float
    dl_mm: float
    du_mm: float
    vl_mm_s: float
    vu_mm_s: float
    contact: bool
    tissue_state: str


class Plant(abc.ABC):
    """A forceps set-up: simulated or over a serial link. Use as a context manager."""

    #: control period (s) at which ``write`` is expected
    period_s: float

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> Measurement:
        """Start a run (seeded where the plant is random); returns the first measurement."""

    @abc.abstractmethod
    def read(self) -> Measurement:
        """The newest measurement."""

    @abc.abstractmethod
    def write(self, cmd: Command) -> None:
        """Send a command; a simulated plant advances its clock by one period."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources; a real device is stopped first."""

    def pop_events(self) -> list[Event]:
        """Events since the last call (clipping, limits, grasp events, link faults)."""
        return []

    def truth(self) -> Truth | None:
        """Hidden state where the plant knows it (simulation); ``None`` on hardware."""
        return None

    def describe(self) -> dict[str, Any]:
        """Settings and identity for the run's metadata."""
        return {"plant": type(self).__name__}

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Forces, model state and tissue parameters as the controller sees them.

    ``healthy`` is False when a force could not be formed (no camera frame yet, a NaN
    sensor value); controllers must not act on an unhealthy estimate.

    ``dp_mm`` and ``ds_mm`` are model states: the estimator's estimate of the pulling
    distance d_p and the spring's base d_s, each under that estimator's kinematics (the
    paper's estimator: d_s = d_l, d_p = d_l + d_u; the compensated estimator and the observer:
    d_p = d_l + t_s, the spring's deformation seen by the camera). ``du_mm`` is kept apart:
    the upper driver's encoder d_u exactly as measured, never a model state (NaN where none
    was given).
    """

    time_s: float
    Fg_N: float
    Fp_N: float
    Fs_N: float
    Fd_N: float
    dp_mm: float
    ds_mm: float
    ts_mm: float
    kt_N_per_mm: float
    ct_N_s_per_mm: float
    camera_age_s: float
    healthy: bool
    problem: str = ""
    du_mm: float = math.nan
    #: a stated bound on |estimate - truth| (N), where the estimator states one (the
    #: transmission-aware estimator); NaN = none stated
    Fg_bound_N: float = math.nan
    Fp_bound_N: float = math.nan
    #: the seconds since the gauge's zero was last measured with the jaws open (a tare),
    #: where the estimator tracks its zero (the transmission-aware one); NaN = none tracked
    zero_age_s: float = math.nan


class Reference(Protocol):
    """A pair of force targets over time, in N (``traction.reference`` has the
    implementations)."""

    duration_s: float

    def preview(self, times_s: np.ndarray) -> np.ndarray:
        """Targets at ``times_s``: shape (len(times_s), 2), columns [F_g*, F_p*]."""
        ...

    def at(self, t_s: float) -> tuple[float, float]:
        """(F_g*, F_p*) at ``t_s``."""
        ...

    def describe(self) -> dict: ...


@runtime_checkable
class Estimator(Protocol):
    """Raw sensors -> forces: ``update(measurement) -> Estimate`` once per control period,
    ``reset()`` before a run; ``name`` for the run's metadata and ``params`` (the model it
    assumes) where it has one."""

    name: str

    def reset(self) -> None: ...

    def update(self, m: Measurement) -> Estimate: ...


class Controller(abc.ABC):
    """``controller(t, estimate, reference) -> Command``; ``reset()`` before a run."""

    name: str = "controller"
    #: 0 when the last command is the controller's own; nonzero codes mean a fallback
    status: int = 0

    @abc.abstractmethod
    def __call__(self, t: float, est: Estimate, ref: Reference) -> Command:
        """The command for the period starting at ``t``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any internal state (integrators, warm starts)."""

    def pop_events(self) -> list[Event]:
        """Events since the last call (fallbacks, recoveries)."""
        return []

    def command_sent(self, cmd: Command, limited: bool) -> None:  # noqa: B027 - optional hook
        """After each call: the command the supervisor sent, and whether it differs from this
        controller's (scaled, filtered, or a reaction while it held). For anti-windup: an
        integrator should not wind up on an error the command it asked for did not act on."""

    def describe(self) -> dict[str, Any]:
        return {"controller": self.name}
