"""Controllers behind one interface, and a registry by name for the CLI and studies."""

from __future__ import annotations

from traction.control.base import Controller
from traction.control.modes import MODES, ModeSchedule
from traction.control.simple import DecoupledP, Feedforward, Hold
from traction.model.params import ModelParams

CONTROLLERS = ("pid", "mpc", "mpc-adaptive", "decoupled-p", "feedforward", "hold")

#: each controller's estimator: the PID keeps the paper's; the MPCs use the multi-rate
#: observer (forces at loop rate, the camera's latency compensated: part of their design)
DEFAULT_ESTIMATORS = {"mpc": "observer", "mpc-adaptive": "observer"}


def default_estimator(controller: str) -> str:
    return DEFAULT_ESTIMATORS.get(controller, "paper")


def make_controller(
    name: str,
    params: ModelParams,
    period_s: float,
    schedule: ModeSchedule | None = None,
    mpc: dict | None = None,
    plant=None,
) -> Controller:
    """A controller by name for the nominal model ``params`` at ``period_s``.

    ``schedule`` sets the modes over time for controllers that have modes (default: joint);
    ``mpc`` overrides :class:`~traction.mpc.MPCSettings` fields of the MPCs (e.g.
    ``{"solver": "generated", "generated_dir": "build/mpc"}``). ``plant`` (a simulated
    plant's :class:`~traction.io.sim_settings.PlantSettings`) gives the MPCs the drivers'
    nominal dead band for their backlash inverse: the plant's ``backlash_*_mm`` where its
    ``departures.backlash`` is on, else none (an explicit ``mpc`` setting wins).
    """
    if mpc and name not in ("mpc", "mpc-adaptive"):
        raise ValueError(f"MPC settings {sorted(mpc)} given for controller {name!r}")
    if name == "pid":
        from traction.pid_baseline import PaperPID, PIDSettings

        return PaperPID(params, PIDSettings(period_s=period_s), schedule)
    if plant is not None and name in ("mpc", "mpc-adaptive"):
        d = plant.departures
        b = (d.backlash_lower_mm, d.backlash_upper_mm) if d.backlash else (0.0, 0.0)
        mpc = {"backlash_lower_mm": b[0], "backlash_upper_mm": b[1], **(mpc or {})}
    if name == "mpc":
        from traction.mpc import MPC, MPCSettings
        from traction.settings import override

        s = override(MPCSettings(period_s=period_s), mpc or {})
        return _with_backlash_inverse(MPC(params, s, schedule), s)
    if name == "mpc-adaptive":
        from traction.mpc import MPCSettings
        from traction.mpc.adaptive import AdaptiveMPC
        from traction.settings import override

        s = override(MPCSettings(period_s=period_s), mpc or {})
        return _with_backlash_inverse(AdaptiveMPC(params, s, schedule), s)
    if name == "decoupled-p":
        return DecoupledP(params)
    if name == "feedforward":
        return Feedforward(params, period_s)
    if name == "hold":
        return Hold()
    raise ValueError(f"unknown controller {name!r}; known: {list(CONTROLLERS)}")


def _with_backlash_inverse(ctrl: Controller, s) -> Controller:
    """The MPC with the drivers' dead band crossed (control/backlash.py), where it has one."""
    b = (s.backlash_lower_mm, s.backlash_upper_mm)
    if not any(b):
        return ctrl
    from traction.control.backlash import BacklashInverse

    return BacklashInverse(ctrl, b, s.period_s, tuple(s.u_max), tuple(s.du_max))


__all__ = [
    "CONTROLLERS",
    "MODES",
    "Controller",
    "default_estimator",
    "DecoupledP",
    "Feedforward",
    "Hold",
    "ModeSchedule",
    "make_controller",
]
