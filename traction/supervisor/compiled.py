"""The supervisor's per-cycle checks and shaping, compiled: the engine ``"compiled"`` of the
supervisor (:func:`make_supervisor`, the rig's default where a C compiler is).

``csrc/supervisor.c`` is the C twin of :mod:`traction.supervisor.core`, the readable
reference, kept and tested against it: the same commands, modes and
events (texts included) on recorded runs and on the reference's own tests. Python keeps what
is not arithmetic: a measurement and an estimate of any type sanitized
(:mod:`~traction.supervisor.sanitize`), the controller's output judged (a command, an
exception, garbage), the sequence numbers compared, and each event's text, made from the
numbers the C reports with the condition (:mod:`~traction.supervisor.causes`, which the
reference formats with too). The C keeps every window and every condition's state. Built
once per machine into the build cache, like the plant's step.
"""

from __future__ import annotations

import ctypes
import math
import weakref
from importlib import resources
from typing import Any

from traction.buildcache import BuildError, build_library, env_asks_for, load_once, warn_once
from traction.contracts import PERIOD_S, Command, Event, Measurement, as_real
from traction.supervisor.causes import cleared, started, text
from traction.supervisor.core import NOT_ADMITTED, Supervisor
from traction.supervisor.sanitize import sanitize_measurement
from traction.supervisor.settings import CONDITIONS, SupervisorSettings

LIBRARY = "libtraction_supervisor.so"
CFLAGS = "-O2 -fPIC -shared -std=c99 -ffp-contract=off"  # (bit for bit: no fused multiply-adds)
#: the engines :func:`make_supervisor` accepts (``auto``: compiled where it can be built)
ENGINES = ("auto", "compiled", "python")
#: SupervisorSettings fields in the order of the C's S_* (then the period, k_s, k_t)
SETTINGS = (
    "v1_max_mm_s v2_max_mm_s a1_max_mm_s2 a2_max_mm_s2 dl_min_mm dl_max_mm du_min_mm "
    "du_max_mm Fg_max_N Fp_max_N Fs_min_N Fs_max_N gauge_range_N release_mm_s backoff_mm_s "
    "camera_stale_s camera_frozen_frames gauge_stuck_periods gauge_noise_N camera_drop_frac "
    "jump_N grasp_lost_N grasp_lost_s deadline_s overrun_latch latch_after clear_s "
    "time_jump_s command_tol_mm_s command_window_s travel_margin_mm cable_mm_per_N "
    "cable_residual_mm cable_window_s cable_dF_N cable_arm_N pull_slack_mm pull_slack_N "
    "force_filter stiffening_per_mm filter_margin stop_lag_s"
).split()
NAMES = tuple(CONDITIONS)
#: the step's inputs (``supervisor.c``'s I_*), an event record's doubles, the records a
#: drain holds: the C reports them and the loader checks
N_IN, REC, MAX_EVENTS = 26, 10, 256
MODES = ("normal", "hold", "backoff", "release", "stop")  # MODE_CODES' order
_CODE = {"log": 0, "hold": 1, "backoff": 2, "release": 3, "stop": 4}
_K_COMMAND, _K_EXCEPTION, _K_GARBAGE, _K_NOT_ADMITTED = 0, 1, 2, 3


class EngineUnavailable(BuildError):
    """The compiled supervisor cannot be built or loaded here."""


def _names(mask: float, names: tuple[str, ...]) -> list[str]:
    return [n for i, n in enumerate(names) if int(mask) >> i & 1]


#: the C's numbers for a condition -> the values its text takes (default: the first n)
_DECODE = {
    "time_jump": lambda v: (True, 0.0, v[1]) if v[0] == 0 else (False, v[1], v[2]),
    "sensor_invalid": lambda v: (
        _names(v[0], ("F_d", "d_l", "d_u", "t_s")),
        _names(v[1], ("d_l", "d_u")),
    ),
    "camera_frozen": lambda v: (v[0] == 0, v[1], v[2], v[3]),
    "travel_end": lambda v: (_names(v[0], ("lower", "upper")),),
    "travel_guard": lambda v: ([i for i in (0, 1) if int(v[0]) >> i & 1],),
}
_N_VALUES = {
    "time_backwards": 2,
    "sequence_restart": 2,
    "gauge_saturated": 1,
    "camera_stale": 1,
    "camera_out_of_order": 2,
    "camera_degraded": 1,
    "gauge_stuck": 2,
    "gauge_noisy": 1,
    "command_mismatch": 4,
    "sensor_inconsistent": 1,
    "frame_gap": 1,
    "Fg_over_limit": 1,
    "Fp_over_limit": 1,
    "spring_over_range": 1,
    "spring_under_range": 1,
    "force_jump": 3,
    "grasp_lost": 3,
    "pull_without_force": 3,
    "controller_repeated_errors": 1,
    "deadline_overrun": 1,
    "deadline_overruns": 1,
    "speed_scaled": 3,
    "force_bound": 4,
}


def _source() -> dict[str, str]:
    return {
        "supervisor.c": (
            resources.files("traction.supervisor") / "csrc" / "supervisor.c"
        ).read_text()
    }


_loaded: dict[str, Any] = {}


def library():
    """The loaded library (built on first use); :class:`EngineUnavailable` if it cannot be."""
    return load_once(_loaded, _load, EngineUnavailable)


def _load():
    path = build_library(
        "supervisor", LIBRARY, _source(), CFLAGS, EngineUnavailable, "the supervisor"
    )
    lib = ctypes.PyDLL(str(path))  # keeps the GIL (see traction.plant.sim.compiled)
    sizes = [ctypes.c_int() for _ in range(4)]
    max_events = lib.traction_sup_sizes(*map(ctypes.byref, sizes))
    ncond, nset, nin, rec = (x.value for x in sizes)
    lib.traction_sup_name.restype = ctypes.c_char_p
    names = tuple(lib.traction_sup_name(i).decode() for i in range(ncond))
    if (names, nset, nin, rec, max_events) != (NAMES, len(SETTINGS) + 3, N_IN, REC, MAX_EVENTS):
        raise EngineUnavailable(
            "the supervisor library's layout is not this module's "
            f"({ncond} conditions, {nset} settings, {nin} inputs, records of {rec})"
        )
    vp, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    lib.traction_sup_new.restype = vp
    lib.traction_sup_new.argtypes = [vp, vp]
    lib.traction_sup_free.argtypes = [vp]
    lib.traction_sup_reset.argtypes = [vp]
    lib.traction_sup_admit.argtypes = [vp, d, i, d, d]
    lib.traction_sup_admit.restype = i
    lib.traction_sup_request.argtypes = [vp, d, i, i]
    lib.traction_sup_step.argtypes = [vp, vp, vp]
    lib.traction_sup_step.restype = i
    lib.traction_sup_events.argtypes = [vp, vp]
    lib.traction_sup_events.restype = i
    lib.traction_sup_state.argtypes = [vp, vp, vp, vp, vp]
    lib.traction_sup_set_u_prev.argtypes = [vp, d, d]
    return lib


class CompiledSupervisor(Supervisor):
    """:class:`~traction.supervisor.Supervisor` with its per-cycle work in C (see the module
    docstring); the same interface, the same commands and events. ``active``, ``latched``
    and ``u_prev`` are read from the C; the reference's private windows do not exist here."""

    engine = "compiled"

    def _prepare(self) -> None:
        """The C state, for the settings, period and stiffnesses Supervisor.__init__ checked."""
        self._lib = lib = library()
        vals = [float(getattr(self.settings, n)) for n in SETTINGS] + [self.T, self.ks, self.kt]
        cset = (ctypes.c_double * len(vals))(*vals)
        react = (ctypes.c_int * len(NAMES))(*(_CODE[CONDITIONS[n]] for n in NAMES))
        ctx = lib.traction_sup_new(ctypes.addressof(cset), ctypes.addressof(react))
        if not ctx:
            raise MemoryError("the compiled supervisor could not allocate its state")
        self._ctx = ctx
        self._free = weakref.finalize(self, lib.traction_sup_free, ctx)
        self._in = (ctypes.c_double * N_IN)()
        self._out = (ctypes.c_double * 6)()
        self._evbuf = (ctypes.c_double * (MAX_EVENTS * REC))()
        self._step_fn = lib.traction_sup_step
        self._args = (ctx, ctypes.addressof(self._in), ctypes.addressof(self._out))
        self._request_cause = ""

    def __reduce__(self):
        raise TypeError(
            "a compiled supervisor's state lives in C and is not copied; make one with "
            "make_supervisor(...) (or engine='python' for a copyable one)"
        )

    def reset(self) -> None:
        self.drift.reset()
        self._lib.traction_sup_reset(self._ctx)
        self.events: list[Event] = []
        self.mode = "normal"
        self.limited = False
        self.letting_go = False
        self._seq_last: int | None = None
        self._admitted = None
        self._garbage: list[str] = []
        self._why_ctx: dict[str, Any] = {}
        self.t_admitted = 0.0

    # ------------------------------------------------------------- the C's state
    def _state(self):
        u = (ctypes.c_double * 2)()
        n = len(NAMES)
        active, latched, since = (ctypes.c_int * n)(), (ctypes.c_int * n)(), (ctypes.c_double * n)()
        self._lib.traction_sup_state(self._ctx, u, active, latched, since)
        return u, active, latched, since

    @property
    def active(self) -> dict[str, float]:
        _, active, _, since = self._state()
        return {n: since[i] for i, n in enumerate(NAMES) if active[i]}

    @property
    def latched(self) -> set[str]:
        _, _, latched, _ = self._state()
        return {n for i, n in enumerate(NAMES) if latched[i]}

    @property
    def u_prev(self) -> tuple[float, float]:
        u = self._state()[0]
        return u[0], u[1]

    @u_prev.setter
    def u_prev(self, value) -> None:
        self._lib.traction_sup_set_u_prev(self._ctx, float(value[0]), float(value[1]))

    def _drain(self) -> None:
        n = self._lib.traction_sup_events(self._ctx, self._evbuf)
        b = self._evbuf
        for j in range(n):
            r = b[REC * j : REC * (j + 1)]
            name, t = NAMES[int(r[1])], r[2]
            if r[0] == 0:
                if name in self.REQUESTS:
                    cause = self._request_cause or name
                else:
                    v = r[4:]
                    dec = _DECODE.get(name)
                    cause = text(name, self, *(dec(v) if dec else v[: _N_VALUES.get(name, 0)]))
                self.events.append(started(t, name, cause))
            else:
                self.events.append(cleared(t, name, r[3]))

    # ------------------------------------------------------------- the interface
    def request(self, t: float, name: str, on: bool, cause: str = "") -> None:
        t = self._request_time(t, name)
        if on and name == "operator_abort":
            self.letting_go = True
        self._request_cause = cause
        self._lib.traction_sup_request(self._ctx, t, NAMES.index(name), int(bool(on)))
        self._drain()

    def admit(self, m: Measurement) -> bool:
        raw = m
        m, bad = sanitize_measurement(m)
        self._admitted = (raw, m, bad)
        seq = self._seq_last if "seq" in bad and self._seq_last is not None else m.seq
        last = self._seq_last
        restart = last is not None and seq < last
        ok = self._lib.traction_sup_admit(
            self._ctx,
            m.time_s,
            int(restart),
            float(last if last is not None else 0),
            float(seq),
        )
        self._drain()
        if ok:
            self._seq_last = seq
        return bool(ok)

    def step(
        self,
        t: float,
        m: Measurement,
        est,
        cmd,
        compute_s: float = 0.0,
        controller_status: int = 0,
        pulls_tissue: bool = True,
    ) -> Command:
        if not self.settings.enabled:
            return cmd if isinstance(cmd, Command) else Command.hold()
        t, m, est = self._inputs(t, m, est, cmd, controller_status)
        u1 = u2 = 0.0
        if cmd is NOT_ADMITTED:
            kind = _K_NOT_ADMITTED
        elif isinstance(cmd, BaseException):
            kind = _K_EXCEPTION
        elif isinstance(cmd, Command) and cmd.is_finite():
            kind = _K_COMMAND
            u1, u2 = float(cmd.u1_mm_s), float(cmd.u2_mm_s)
        else:
            kind = _K_GARBAGE
        c = as_real(compute_s)
        self._in[:] = (
            t,
            m.time_s,
            m.Fd_N,
            m.ts_mm,
            m.cam_frame_id,
            m.cam_time_s,
            m.dl_mm,
            m.du_mm,
            m.u1_applied_mm_s,
            m.u2_applied_mm_s,
            m.flags,
            est.Fg_N,
            est.Fp_N,
            est.Fs_N,
            est.Fd_N,
            est.dp_mm,
            est.ts_mm,
            est.kt_N_per_mm,
            est.healthy,
            bool(self._garbage),
            kind,
            u1,
            u2,
            math.nan if c is None else c,
            controller_status not in (0, 3),  # 3: the MPC's own answer, re-solved
            bool(pulls_tissue),
        )
        self._step_fn(*self._args)
        out = self._out
        if out[5]:
            raise MemoryError("the compiled supervisor ran out of memory for its windows")
        if out[4]:
            self._drain()
        self.mode = MODES[int(out[2])]
        self.limited = out[3] != 0.0
        return Command(out[0], out[1])


def make_supervisor(
    settings: SupervisorSettings | None = None,
    period_s: float = PERIOD_S,
    ks_N_per_mm: float = 2.5,
    kt_N_per_mm: float = 0.25,
    engine: str = "auto",
) -> Supervisor:
    """A supervisor with the engine asked for: ``"compiled"`` (C; an error where it cannot be
    built), ``"python"`` (the reference) or ``"auto"`` (compiled where a C compiler is, else
    the reference, said once). ``$TRACTION_SUPERVISOR_ENGINE=python`` keeps auto on the
    reference."""
    if engine not in ENGINES:
        raise ValueError(f"supervisor engine {engine!r}: choose one of {ENGINES}")
    if engine == "auto" and env_asks_for("TRACTION_SUPERVISOR_ENGINE", ENGINES, "python"):
        engine = "python"
    if engine != "python":
        try:
            return CompiledSupervisor(settings, period_s, ks_N_per_mm, kt_N_per_mm)
        except EngineUnavailable as exc:
            if engine == "compiled":
                raise
            why = f"the supervisor runs its Python engine: {exc}"
            warn_once(why)
            sup = Supervisor(settings, period_s, ks_N_per_mm, kt_N_per_mm)
            sup.engine_fallback = why
            return sup
    return Supervisor(settings, period_s, ks_N_per_mm, kt_N_per_mm)
