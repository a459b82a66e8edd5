"""The fault campaign's scenarios and their injection: what each fault is, what detects it,
and the faulty plant and controller that inject it into a closed-loop run from its onset."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
from pathlib import Path

import numpy as np

from traction.contracts import Command, Measurement, Plant
from traction.control.base import Controller, Wrapper
from traction.mpc.qp import solve_interior_point
from traction.plant import SimulatedPlant
from traction.reference import PiecewiseLinear, traction_profile

#: the campaign's force limits (N): it narrows the run's (``SupervisorSettings``, whose defaults
#: are ``traction.contracts.FG_MAX_N``/``FP_MAX_N``) to these, as a lab file's [supervisor] would
CAMPAIGN_FG_LIMIT_N, CAMPAIGN_FP_LIMIT_N = 0.3, 2.4

#: the campaign's limits' names until 0.x
_RENAMED = {"FG_MAX_N": "CAMPAIGN_FG_LIMIT_N", "FP_MAX_N": "CAMPAIGN_FP_LIMIT_N"}


def __getattr__(name: str):
    new = _RENAMED.get(name)
    if new is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from traction.deprecation import warn_deprecated

    warn_deprecated(f"{__name__}.{name} is now {new}")
    return globals()[new]


TOLERANCE = 0.02  # the target: true forces never more than 2 % over the limits


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    detects: tuple[str, ...]  # event kinds that mean "this fault was detected"
    link: bool = False
    controllers: tuple[str, ...] | None = None  # None: every controller
    onset_s: tuple[float, float] | None = None  # (long, short) onset; None: mid-pull
    known_gap: str = ""  # why this fault can go undetected (stated in the table and docs/safety.md)
    #: a fault whose harm the limits bound: undetected is safe if the true forces held
    bounded_ok: bool = False
    #: run in the short (4 s, CI) campaign too; the gauge drifts need the traction profile's
    #: steady targets (tests/drift/test_drift.py runs a representative set of them at full length)
    short: bool = True


#: the gauge-drift scenarios: each rate (N/s) from each onset (long, short timing: before the
#: grasp, in the grasp's hold, mid-pull (no suffix: the campaign's first four), in the hold)
DRIFT_RATES = ("-0.3", "-0.1", "-0.03", "+0.03", "+0.1", "+0.3")
DRIFT_ONSETS = {"_at_0s": (0.0, 0.0), "_at_6s": (6.0, 0.7), "": None, "_at_19s": (19.0, 3.3)}
DRIFT_DETECTS = ("gauge_drift", "sensor_inconsistent")
#: where a drift passes the limits before it is caught (measured: docs/safety.md): a zero
#: drifting down during the pull's ramp, on a tissue that stiffens along it
DRIFT_GAP = (
    "a zero drifting down during the pull's ramp: the tissue's secant then falls by the drift "
    "over the ramp's rate plus the drift, which a tissue stiffening along the pull hides; "
    "caught at the hold, past the limit (docs/safety.md)"
)
KNOWN_DRIFT_GAPS = ("gauge_drift_-0.1", "gauge_drift_-0.03_at_6s", "gauge_drift_-0.1_at_6s")


def drift_rate(name: str) -> float:
    """The rate (N/s) of a gauge-drift scenario's name."""
    return float(name.removeprefix("gauge_drift_").split("_at_")[0])


def _drift_scenarios():
    for rate in DRIFT_RATES:
        for suffix, onset in DRIFT_ONSETS.items():
            name = f"gauge_drift_{rate}{suffix}"
            gap = DRIFT_GAP if name in KNOWN_DRIFT_GAPS else ""
            yield Scenario(
                name, DRIFT_DETECTS, onset_s=onset, known_gap=gap, bounded_ok=True, short=False
            )


SCENARIOS = {
    s.name: s
    for s in (
        Scenario("camera_loss_20pct", ("camera_degraded", "camera_stale")),
        Scenario("camera_loss_100pct", ("camera_stale",)),
        Scenario("camera_latency_200ms", ("camera_stale",)),
        Scenario("gauge_noise_x10", ("gauge_noisy",)),
        Scenario("gauge_stuck", ("gauge_stuck",)),
        Scenario("nan_in_du", ("sensor_invalid",)),
        Scenario("stiffness_doubling", ("force_jump", "Fp_over_limit")),
        Scenario("tissue_slip", ("grasp_lost",)),
        Scenario("slip_before_pull", ("pull_without_force",), onset_s=(8.0, 1.0)),
        Scenario("gauge_nan_5pct", ("sensor_invalid",)),
        Scenario("controller_exception", ("controller_error",)),
        Scenario("solver_failure_burst", ("controller_fallback",), controllers=("mpc",)),
        *_drift_scenarios(),
        Scenario("camera_drift_+0.1", ("sensor_inconsistent",)),
        Scenario("camera_frozen_fresh_times", ("camera_frozen",)),
        Scenario("camera_out_of_order", ("camera_out_of_order",)),
        Scenario("device_reset", ("time_backwards", "sequence_restart")),
        Scenario("time_jump", ("time_jump",)),
        Scenario("injected_command", ("command_mismatch",)),
        Scenario("controller_max_speed", ("Fp_over_limit", "Fg_over_limit", "force_bound")),
        Scenario("controller_garbage", ("controller_garbage",)),
        Scenario("sigterm", ("terminated",)),
        Scenario("unwritable_output", ("loop_error",)),
        Scenario("serial_corrupt_1pct", ("frame_gap", "frames_lost"), link=True),
        Scenario("serial_device_reset", ("time_backwards", "sequence_restart"), link=True),
        Scenario("serial_time_jump", ("time_jump",), link=True),
        Scenario("serial_injected_command", ("command_mismatch",), link=True),
        Scenario("serial_absurd_hello", ("run_refused",), link=True),
        Scenario("serial_disconnect", ("link_failed", "loop_error"), link=True),
    )
}


def timing(short: bool) -> dict[str, float]:
    """Fault onset and run length: the traction profile, or a 4 s version for CI."""
    return {"t_fault": 2.5, "duration": 4.0} if short else {"t_fault": 12.0, "duration": 25.0}


def reference(short: bool):
    if short:  # grasp to 0.2 N in 1 s, pull to 1 N over 1-3 s, hold
        return PiecewiseLinear(
            (0.0, 1.0, 3.0, 4.0), (0.0, 0.2, 0.2, 0.2), (0.0, 0.0, 1.0, 1.0), name="traction-short"
        )
    return traction_profile()


class FaultyPlant(Plant):
    """Injects a sensor or tissue fault into a simulated plant from ``t_fault`` on."""

    def __init__(self, inner: SimulatedPlant, scenario: str, t_fault: float, seed: int) -> None:
        self.inner, self.scenario, self.t_fault = inner, scenario, t_fault
        self.period_s = inner.period_s
        self.rng = np.random.default_rng(seed + 999)
        self.reset_state()

    def reset_state(self) -> None:
        self._fired = False
        self._held_cam: tuple | None = None
        self._delayed: list[Measurement] = []
        self._stuck: float | None = None
        self._last_id = None
        self._jumped = False
        self._reset_at: tuple[float, int] | None = None
        self._id0 = 0

    def reset(self, seed=None) -> Measurement:
        self.reset_state()
        return self._fault(self.inner.reset(seed))

    def write(self, cmd: Command) -> None:
        t = self.inner.read().time_s
        if self.scenario == "injected_command" and self.t_fault <= t < self.t_fault + 0.03:
            # a stray COMMAND (another program on the port) runs for three periods
            s = self.inner.settings
            cmd = Command(s.lower.v_max_mm_s, s.upper.v_max_mm_s)
        self.inner.write(cmd)
        t = self.inner.read().time_s
        if t >= self.t_fault and not self._fired:
            self._fired = True
            if self.scenario == "stiffness_doubling":
                self.inner.scale_stiffness(2.0)
            elif self.scenario in ("tissue_slip", "slip_before_pull"):
                self.inner.force_slip()
            elif self.scenario == "sigterm":  # the real signal, to this process
                os.kill(os.getpid(), signal.SIGTERM)
            elif self.scenario == "unwritable_output":  # the disk fills up under the log
                _fill_disk_under(self.out_dir)

    def read(self) -> Measurement:
        return self._fault(self.inner.read())

    def _fault(self, m: Measurement) -> Measurement:
        sc = self.scenario
        self._delayed.append(m)
        self._delayed = self._delayed[-40:]
        if m.time_s < self.t_fault:
            self._held_cam = (m.ts_mm, m.cam_frame_id, m.cam_time_s)
            return m
        if sc in ("camera_loss_20pct", "camera_loss_100pct"):
            new = m.cam_frame_id != self._last_id
            self._last_id = m.cam_frame_id
            p = 1.0 if sc == "camera_loss_100pct" else 0.2
            if new and self.rng.random() >= p:
                self._held_cam = (m.ts_mm, m.cam_frame_id, m.cam_time_s)
            ts, fid, ct = self._held_cam
            return dataclasses.replace(m, ts_mm=ts, cam_frame_id=fid, cam_time_s=ct)
        if sc == "camera_latency_200ms":  # frames arrive 150 ms later than the nominal 50
            old = self._delayed[max(0, len(self._delayed) - 16)]
            return dataclasses.replace(
                m, ts_mm=old.ts_mm, cam_frame_id=old.cam_frame_id, cam_time_s=old.cam_time_s
            )
        if sc == "gauge_noise_x10":
            sigma = self.inner.settings.gauge.noise_N * math.sqrt(99.0)  # total 10x
            return dataclasses.replace(m, Fd_N=m.Fd_N + sigma * self.rng.standard_normal())
        if sc == "gauge_stuck":
            if self._stuck is None:
                self._stuck = m.Fd_N
            return dataclasses.replace(m, Fd_N=self._stuck)
        if sc == "nan_in_du":
            return dataclasses.replace(m, du_mm=math.nan)
        if sc == "gauge_nan_5pct" and self.rng.random() < 0.05:
            return dataclasses.replace(m, Fd_N=math.nan)
        if sc.startswith("gauge_drift_"):  # the gauge's zero drifts at a constant rate
            rate = drift_rate(sc)
            return dataclasses.replace(m, Fd_N=m.Fd_N + rate * (m.time_s - self.t_fault))
        if sc == "camera_drift_+0.1":  # t_s of frames captured after the onset drifts
            drift = 0.1 * max(0.0, m.cam_time_s - self.t_fault)
            return dataclasses.replace(m, ts_mm=m.ts_mm + drift)
        if sc == "camera_frozen_fresh_times":  # one frame's content, stamped with fresh times
            ts, fid, _ = self._held_cam
            return dataclasses.replace(m, ts_mm=ts, cam_frame_id=fid)
        if sc == "camera_out_of_order":  # frame ids swapped in pairs: 11, 10, 13, 12, ...
            return dataclasses.replace(m, cam_frame_id=m.cam_frame_id ^ 1)
        if sc == "device_reset":  # the device restarts: its clock and sequence from zero
            t0, seq0 = self._origin(m)
            return dataclasses.replace(
                m,
                time_s=m.time_s - t0,
                cam_time_s=m.cam_time_s - t0,
                seq=m.seq - seq0,
                cam_frame_id=max(0, m.cam_frame_id - self._id0),
            )
        if sc == "time_jump" and not self._jumped:  # one frame stamped 2^64 - 1 us
            self._jumped = True
            return dataclasses.replace(m, time_s=(2**64 - 1) * 1e-6)
        return m

    def _origin(self, m: Measurement) -> tuple[float, int]:
        if self._reset_at is None:
            self._reset_at = (m.time_s, m.seq)
            self._id0 = m.cam_frame_id
        return self._reset_at

    def pop_events(self):
        return self.inner.pop_events()

    def truth(self):
        return self.inner.truth()

    def describe(self):
        return {**self.inner.describe(), "fault": self.scenario, "t_fault": self.t_fault}


def _fill_disk_under(folder: Path) -> None:
    """Every file this process has open in ``folder`` now writes to /dev/full (ENOSPC on
    every write, as a full disk; it works as root, where a read-only folder would not)."""
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if Path(target).parent == Path(folder).resolve():
                os.dup2(full, int(fd))
    finally:
        os.close(full)


class FaultyController(Wrapper):
    """Raises, or makes the MPC's solver fail, during a window after ``t_fault``."""

    def __init__(self, inner: Controller, scenario: str, t_fault: float, window_s: float = 0.5):
        super().__init__(inner)
        self.scenario, self.t_fault, self.window = scenario, t_fault, window_s

    def __call__(self, t, est, ref):
        burst = self.t_fault <= t < self.t_fault + self.window
        if self.scenario == "controller_exception" and burst:
            raise RuntimeError("injected controller fault")
        if self.scenario == "controller_max_speed" and t >= self.t_fault:
            return Command(25.0, 5.0)  # both drivers at their top speed
        if self.scenario == "controller_garbage" and burst:
            k = int((t - self.t_fault) / 0.01) % 4
            bad = (np.array([1.0, 2.0]), "5", 1j, 10**400)[k]
            return Command(bad, 0.0)
        gen = getattr(_innermost(self.inner), "_gen", None)
        if self.scenario == "solver_failure_burst" and gen is not None:
            # the generated step's solve reports its iteration limit through the burst
            _fail_generated(gen, burst)
        elif self.scenario == "solver_failure_burst" and getattr(self.inner, "_solver", None):
            # both solvers fail: OSQP at one iteration, and the Clarabel re-solve as well
            s, mpc = self.inner.settings, _innermost(self.inner)
            self.inner._solver.update_settings(max_iter=1 if burst else s.max_iter)
            mpc.resolver = _failing_resolve if burst else solve_interior_point
        return self.inner(t, est, ref)


def _innermost(ctrl: Controller) -> Controller:
    while isinstance(ctrl, Wrapper):
        ctrl = ctrl.inner
    return ctrl


def _fail_generated(gen, on: bool) -> None:
    """The compiled step's call returns status 1 (iteration limit) while ``on``: the C
    solve still runs (its filter state moves on), its answer is refused as a failure."""
    real = gen.__dict__.get("_real_call")
    if on and real is None:
        real = gen._real_call = gen.call
        gen.call = lambda: real() * 0 + 1
    elif not on and real is not None:
        gen.call = real
        del gen._real_call


def _failing_resolve(*_args):
    return None, "injected solver failure"
