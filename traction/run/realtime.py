"""The real-time runner: the closed loop on absolute deadlines, with cyclictest-style timing.

Cycle k is due at ``start + k T`` on the monotonic clock (``time.perf_counter``): the runner
sleeps until ``spin_s`` before the deadline and then spins, so the wake-up is the deadline to
within a few microseconds unless the OS is late. Per cycle it records the wake-up latency
(wake - deadline), the time spent in the estimator, the controller, the plant I/O (write +
read; for the simulated plant on the wall clock that includes simulating the period) and the
rest (supervisor, log); a **deadline miss** is a cycle whose work ends after the next cycle's
deadline. A late cycle is not skipped: the next one starts at once (the deadlines stay on the
grid, so lateness never accumulates into drift).

Garbage collection is collected, frozen and disabled for the loop (re-enabled after). Where
permitted, the process is pinned to ``cpu`` (``os.sched_setaffinity``), set to SCHED_FIFO at
``fifo_priority`` and its memory locked (``mlockall``); where not (no CAP_SYS_NICE, rtprio
limit 0, a container), the run goes on and the report says what was refused and why.

``clock="sim"`` runs on the simulated clock (no waiting, as fast as it computes): the
compute statistics are the same kind, the latency is not measured.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import gc
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from traction.contracts import PERIOD_S
from traction.settings import SettingsError, param, validate

PHASES = ("estimate", "control", "io", "other")


@dataclasses.dataclass(frozen=True)
class RealtimeSettings:
    # the loop's rate is the plant's (1 / period_s); this default is the default period's
    rate_hz: float = param(1.0 / PERIOD_S, lo=1.0, hi=20000.0, unit="Hz", doc="loop rate")
    clock: str = "wall"  # "wall": real time; "sim": the simulated clock, no waiting
    # spin, don't sleep: on a general-purpose kernel a sleep's wake-up is late by up to ms
    # (measured here: p99.9 about 1 ms with a 200 us spin, 9 us spinning); costs one core
    spin_s: float = param(
        1.0, lo=0.0, hi=1.0, unit="s", doc="sleep until this long before the deadline, then spin"
    )
    cpu: int = param(-1, lo=-1, doc="pin to this CPU (-1: no pinning)")
    fifo_priority: int = param(0, lo=0, hi=99, doc="SCHED_FIFO priority (0: stay SCHED_OTHER)")
    lock_memory: bool = True  # mlockall where permitted
    # release the GIL while spinning (time.sleep(0)): needed when another thread must run
    # between cycles, e.g. the serial plant's reader (measured here at 1 kHz against the
    # emulator: 1.8 % misses holding the GIL, 0.7 % yielding); costs the simulated plant
    # (0.1 % -> 0.7 %: each yield hands the GIL to the log writer)
    yield_gil: bool = False
    # the log's rows are formatted in a cycle's spare time (instead of spinning), up to this
    # long before the next deadline: a row takes 15-50 us here (traction.runlog.writer)
    idle_margin_s: float = param(
        0.0002, lo=0.0, hi=1.0, unit="s", doc="spare-time work stops this long before a deadline"
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.clock not in ("wall", "sim"):
            raise SettingsError(f"RealtimeSettings.clock = {self.clock!r}: choose 'wall' or 'sim'")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def _prepare_process(s: RealtimeSettings) -> dict[str, str]:
    """Affinity, SCHED_FIFO, mlockall: what was done, or why not."""
    notes: dict[str, str] = {}
    if s.cpu >= 0:
        try:
            os.sched_setaffinity(0, {s.cpu})
            notes["affinity"] = f"pinned to CPU {s.cpu}"
        except (OSError, AttributeError, ValueError) as exc:
            notes["affinity"] = f"not pinned: {exc}"
    else:
        notes["affinity"] = "not requested"
    if s.fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.fifo_priority))
            notes["scheduler"] = f"SCHED_FIFO priority {s.fifo_priority}"
            if s.spin_s >= s.period_s:
                notes["scheduler"] += (
                    " - warning: spinning the whole period at real-time priority meets the "
                    "kernel's RT throttling (kernel.sched_rt_runtime_us): expect stalls of "
                    "tens of ms; give --spin-us below the period"
                )
        except (OSError, AttributeError) as exc:
            notes["scheduler"] = (
                f"SCHED_OTHER: SCHED_FIFO refused ({exc}); it needs CAP_SYS_NICE or an "
                "rtprio limit (ulimit -r), which containers and shared machines rarely grant"
            )
    else:
        notes["scheduler"] = "SCHED_OTHER (SCHED_FIFO not requested)"
    if s.lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
                err = ctypes.get_errno()
                notes["memory"] = f"not locked: mlockall failed ({os.strerror(err)})"
            else:
                notes["memory"] = "locked (mlockall)"
        except (OSError, AttributeError) as exc:
            notes["memory"] = f"not locked: {exc}"
    else:
        notes["memory"] = "not requested"
    return notes


class Pacer:
    """Absolute deadlines and the per-cycle timing record; the loop calls ``wait(k)`` at the
    top of cycle k and ``done(k, stamps)`` at its end."""

    def __init__(self, settings: RealtimeSettings) -> None:
        self.s = settings
        self.T = settings.period_s
        self.start: float | None = None
        self._wake = 0.0
        self.notes: dict[str, str] = {}
        #: work for the spare time of a cycle (the loop sets the streamed log's
        #: ``Recorder.idle``): called with the time to stop by, before the spin to the deadline
        self.idle: Any = None
        self._alloc(0)

    #: cycles recorded before the record first grows (a run without a duration: 10 min)
    FIRST_S = 600.0

    def _alloc(self, n: int | None) -> None:
        self.n = n
        self.n_done = 0
        self.misses = 0  # so far (read live by the console)
        cap = round(self.FIRST_S / self.T) if n is None else n
        self.latency = np.full(cap, np.nan)
        self.phase = {p: np.zeros(cap) for p in PHASES}
        self.busy = np.zeros(cap)
        self.miss = np.zeros(cap, dtype=bool)

    def _grow(self) -> None:
        """Double the record (a run without a duration; rare: once per doubling)."""
        cap = len(self.busy)
        self.latency = np.concatenate([self.latency, np.full(cap, np.nan)])
        self.phase = {p: np.concatenate([x, np.zeros(cap)]) for p, x in self.phase.items()}
        self.busy = np.concatenate([self.busy, np.zeros(cap)])
        self.miss = np.concatenate([self.miss, np.zeros(cap, dtype=bool)])

    def begin(self, n: int | None) -> None:
        """Before cycle 0 of ``n`` (None: until the loop stops): prepare the process, switch
        GC off, fix the deadlines."""
        self._alloc(n)
        self.notes = _prepare_process(self.s)
        gc.collect()
        gc.freeze()
        self._gc_was = gc.isenabled()
        gc.disable()
        self.notes["gc"] = "collected, frozen and disabled during the loop"
        self.start = time.perf_counter() + self.T

    def end(self) -> None:
        self.idle = None
        if getattr(self, "_gc_was", True):
            gc.enable()
        gc.unfreeze()

    def wait(self, k: int) -> None:
        if k >= len(self.busy):
            self._grow()
        if self.s.clock == "sim":
            self._wake = time.perf_counter()
            return
        deadline = self.start + k * self.T
        now = time.perf_counter()
        if self.idle is not None and now < deadline - self.s.idle_margin_s:
            self.idle(deadline - self.s.idle_margin_s)
            now = time.perf_counter()
        if deadline - now > self.s.spin_s:
            time.sleep(deadline - now - self.s.spin_s)
        if self.s.yield_gil:  # spin, letting other threads (a serial reader) take the GIL
            while time.perf_counter() < deadline:
                time.sleep(0)
        else:
            while time.perf_counter() < deadline:
                pass
        self._wake = time.perf_counter()
        self.latency[k] = self._wake - deadline

    def done(self, k: int, t_est: float, t_ctrl: float, t_other: float, t_end: float) -> None:
        """Stamps: end of estimate, end of control, end of supervisor + log, end of I/O."""
        w = self._wake
        self.phase["estimate"][k] = t_est - w
        self.phase["control"][k] = t_ctrl - t_est
        self.phase["other"][k] = t_other - t_ctrl
        self.phase["io"][k] = t_end - t_other
        self.busy[k] = t_end - w
        if self.s.clock == "wall" and t_end > self.start + (k + 1) * self.T:
            self.miss[k] = True
            self.misses += 1
        self.n_done = k + 1

    # ------------------------------------------------------------------ report
    def summary(self, n_done: int | None = None) -> dict[str, Any]:
        n = self.n_done if n_done is None else n_done

        def stats(x: np.ndarray) -> dict[str, float] | None:
            x = x[:n]
            x = x[np.isfinite(x)]
            if not len(x):
                return None
            q = np.percentile(x, [50, 99, 99.9]) * 1e6
            return {
                "p50_us": float(q[0]),
                "p99_us": float(q[1]),
                "p99_9_us": float(q[2]),
                "max_us": float(x.max() * 1e6),
            }

        misses = int(self.miss[:n].sum())
        return {
            "cycles": n,
            "rate_hz": self.s.rate_hz,
            "period_us": self.T * 1e6,
            "clock": self.s.clock,
            "wakeup_latency": stats(self.latency),
            "cycle_busy": stats(self.busy),
            **{p: stats(self.phase[p]) for p in PHASES},
            "deadline_misses": misses if self.s.clock == "wall" else None,
            "miss_rate": (misses / n if n else 0.0) if self.s.clock == "wall" else None,
            "process": self.notes,
        }

    def table(self, summary: dict[str, Any]) -> str:
        rows = [
            "| quantity | p50 (us) | p99 (us) | p99.9 (us) | max (us) |",
            "|---|---|---|---|---|",
        ]
        for key, label in (
            ("wakeup_latency", "wake-up latency"),
            ("cycle_busy", "cycle busy (all work)"),
            ("estimate", "estimate"),
            ("control", "control"),
            ("io", "plant I/O"),
            ("other", "supervisor + log"),
        ):
            v = summary[key]
            if v is None:
                rows.append(f"| {label} | - | - | - | - |")
            else:
                rows.append(
                    f"| {label} | {v['p50_us']:.1f} | {v['p99_us']:.1f} | "
                    f"{v['p99_9_us']:.1f} | {v['max_us']:.1f} |"
                )
        return "\n".join(rows)

    def write(self, out_dir: str | Path, n_done: int | None = None) -> dict[str, Any]:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = self.n_done if n_done is None else n_done
        summary = self.summary(n)
        (out / "timing.json").write_text(json.dumps(summary, indent=2) + "\n")
        cols = {
            "latency_s": self.latency[:n],
            **{f"{p}_s": self.phase[p][:n] for p in PHASES},
            "busy_s": self.busy[:n],
            "miss": self.miss[:n].astype(float),
        }
        header = ",".join(["cycle", *cols])
        data = np.column_stack([np.arange(n), *cols.values()])
        np.savetxt(out / "timing.csv", data, delimiter=",", header=header, comments="", fmt="%.9g")
        self.plot(out / "timing.png", n, summary["deadline_misses"])
        return summary

    def plot(self, path: str | Path, n: int, misses: int | None) -> None:

        from traction.plotting import subplots

        fig, axes = subplots(1, 2, figsize=(11, 4))
        T_us = self.T * 1e6
        for ax, (x, title) in zip(
            axes,
            ((self.latency[:n], "wake-up latency"), (self.busy[:n], "cycle busy time")),
            strict=True,
        ):
            x = x[np.isfinite(x)] * 1e6
            if len(x):
                top = max(float(x.max()), T_us if title.startswith("cycle") else 1.0) * 1.05
                bins = np.linspace(0.0, top, 200)
                ax.hist(x, bins=bins, log=True, color="tab:blue")
                ax.axvline(np.percentile(x, 99.9), color="tab:orange", ls="--", label="p99.9")
            if title.startswith("cycle"):
                ax.axvline(T_us, color="tab:red", label=f"period {T_us:.0f} µs")
            ax.set_xlabel(f"{title} (µs)")
            ax.ticklabel_format(axis="x", style="plain", useOffset=False)  # no "1e6" factor
            ax.set_ylabel("cycles (log)")
            ax.set_title(title)
            if ax.get_legend_handles_labels()[0]:
                ax.legend()
            else:
                ax.text(0.5, 0.5, "not measured (sim clock)", ha="center", transform=ax.transAxes)
        miss = "" if misses is None else f", {misses} deadline misses"
        fig.suptitle(f"{n} cycles at {self.s.rate_hz:g} Hz ({self.s.clock} clock){miss}")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
