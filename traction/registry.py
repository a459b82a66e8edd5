"""Controllers by name, built on the one owner of the drivers' limits and the period.

The MPCs plan inside the limits the run's supervisor enforces (:class:`~traction.supervisor.
SupervisorSettings`, derived from the plant's settings or a device's HELLO: see
:func:`traction.run.limits`): their input and move bounds and their force limits are those
limits, a configured MPC value may only be tighter, and a controller's period is the plant's.
A configured value that disagrees is a :class:`~traction.settings.SettingsError` naming both.
"""

from __future__ import annotations

from typing import Any

from traction.contracts import Controller
from traction.control import CONTROLLERS, DEFAULT_ESTIMATORS, default_estimator
from traction.control.modes import ModeSchedule
from traction.control.simple import DecoupledP, Feedforward, Hold
from traction.model.params import ModelParams
from traction.settings import SettingsError, _renamed, override

#: the MPCSettings fields bounded by the run's limit of the same name (SupervisorSettings);
#: a mapping field -> limit as it was before the names were shared, so ``.items()`` still works
MPC_LIMITS = {
    k: k
    for k in ("v1_max_mm_s", "v2_max_mm_s", "a1_max_mm_s2", "a2_max_mm_s2", "Fg_max_N", "Fp_max_N")
}


def check_period(what: str, period_s: float, plant_period_s: float) -> None:
    """A controller's period must be the plant's: a ``SettingsError`` naming both."""
    if isinstance(period_s, bool) or not isinstance(period_s, int | float):
        raise SettingsError(f"{what} period_s = {period_s!r}: expected a number of seconds")
    if abs(float(period_s) - float(plant_period_s)) > 1e-12:
        raise SettingsError(
            f"{what} period_s = {period_s} s but the plant's settings say period_s = "
            f"{plant_period_s} s: "
            "a controller runs at its plant's period (leave it out to inherit it)"
        )


def inherit_period(where: str, table: dict[str, Any] | None, period_s: float) -> dict[str, Any]:
    """A controller's settings ``table`` without its ``period_s``, which may only repeat the
    plant's (``period_s``, the one owner): the controller is given the plant's."""
    table = dict(table or {})
    if "period_s" in table:
        check_period(where, table.pop("period_s"), period_s)
    return table


def check_tables(period_s: float, pid: dict[str, Any], mpc: dict[str, Any]) -> None:
    """The PID's and the MPC's settings tables checked, whichever controller runs (a lab
    file holds both): a bad value is never kept for a later run."""
    from traction.mpc import MPCSettings
    from traction.pid_baseline import PIDSettings

    override(PIDSettings(), inherit_period("[pid]", pid, period_s), "pid")
    override(MPCSettings(), inherit_period("[mpc]", mpc, period_s), "mpc")


def mpc_overrides(
    period_s: float,
    limits: Any | None = None,
    given: dict[str, Any] | None = None,
    where: str = "[mpc]",
) -> dict[str, Any]:
    """The MPC's settings derived from the period and the ``limits`` (a
    ``SupervisorSettings``), with the ``given`` ones; a given limit wider than the
    supervisor's, or a given period other than the plant's, is a ``SettingsError``."""
    from traction.mpc.settings import MPCSettings

    # an old name (MPCSettings.RENAMED) read as the new one first: it is checked and merged
    # with the run's limits under the name they share
    given = dict(_renamed(MPCSettings, inherit_period(where, given, period_s), "mpc"))
    out: dict[str, Any] = {"period_s": period_s}
    spring: dict[str, float] = {}
    if limits is not None:
        for key in MPC_LIMITS:
            bound = float(getattr(limits, key))
            if key in given and isinstance(given[key], int | float) and given[key] > bound:
                raise SettingsError(
                    f"[mpc] {key} = {given[key]} is beyond the run's limit {key} = {bound} (the "
                    "plant's or the device's, narrowed by [supervisor] and --Fg-max-N/--Fp-max-N): "
                    "the MPC may plan inside the run's limits, never past them"
                )
            out[key] = min(bound, 1e9)  # an unchecked limit (inf) is no constraint
        # the spring's range: the MPC's (the sensing range) inside the supervisor's
        base = MPCSettings()
        spring["Fs_max_N"] = min(given.get("Fs_max_N", base.Fs_max_N), float(limits.Fs_max_N))
        spring["Fs_min_N"] = max(given.get("Fs_min_N", base.Fs_min_N), float(limits.Fs_min_N))
    return {**out, **given, **spring}  # a given limit (checked: inside) wins over the bound


def make_controller(
    name: str,
    params: ModelParams,
    period_s: float,
    schedule: ModeSchedule | None = None,
    mpc: dict | None = None,
    plant=None,
    limits=None,
    pid: dict | None = None,
) -> Controller:
    """A controller by name for the nominal model ``params`` at ``period_s``.

    Parameters
    ----------
    name : str
        One of :data:`traction.control.CONTROLLERS`.
    params : ModelParams
        The controller's model of the forceps and tissue.
    period_s : float
        The plant's control period, s.
    schedule : ModeSchedule, optional
        The modes over time for controllers that have modes (default: joint).
    mpc : dict, optional
        :class:`~traction.mpc.MPCSettings` fields for the MPCs (e.g.
        ``{"solver": "generated", "generated_dir": "build/mpc"}``).
    plant : PlantSettings, optional
        A simulated plant's settings: the MPCs' backlash inverse gets the drivers' nominal
        dead band where the plant's ``departures.backlash`` is on (an explicit ``mpc`` value
        wins).
    limits : SupervisorSettings, optional
        The run's limits: the MPCs' input, move and force limits (see :data:`MPC_LIMITS`).
    pid : dict, optional
        :class:`~traction.pid_baseline.PIDSettings` fields for the PID.

    Returns
    -------
    Controller

    Raises
    ------
    ValueError
        An unknown name, or settings given for a controller that does not take them.
    SettingsError
        A setting out of range, a period other than ``period_s``, an MPC limit beyond
        ``limits``.
    """
    is_mpc = name in ("mpc", "mpc-adaptive")
    if mpc and not is_mpc:
        raise ValueError(f"MPC settings {sorted(mpc)} given for controller {name!r}")
    if pid and name != "pid":
        raise ValueError(f"PID settings {sorted(pid)} given for controller {name!r}")
    if name == "pid":
        from traction.pid_baseline import PaperPID, PIDSettings

        s = override(
            PIDSettings(), {**inherit_period("[pid]", pid, period_s), "period_s": period_s}, "pid"
        )
        return PaperPID(params, s, schedule)
    if is_mpc:
        from traction.mpc import MPC, MPCSettings
        from traction.mpc.adaptive import AdaptiveMPC

        given = dict(mpc or {})
        if plant is not None:
            d = plant.departures
            b = (d.backlash_lower_mm, d.backlash_upper_mm) if d.backlash else (0.0, 0.0)
            given = {"backlash_lower_mm": b[0], "backlash_upper_mm": b[1], **given}
        s = override(MPCSettings(), mpc_overrides(period_s, limits, given), "mpc")
        cls = MPC if name == "mpc" else AdaptiveMPC
        return _with_backlash_inverse(cls(params, s, schedule), s)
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
    "DEFAULT_ESTIMATORS",
    "MPC_LIMITS",
    "check_period",
    "check_tables",
    "inherit_period",
    "default_estimator",
    "make_controller",
    "mpc_overrides",
]
