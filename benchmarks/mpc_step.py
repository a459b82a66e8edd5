"""Time per controller step inside the closed loop, for the MPC at N = 10, 20, 40 and the PID.

Run as a script (not a test): ``python benchmarks/mpc_step.py [--repeats R]``. Each
configuration runs the traction profile (25 s at 10 ms: 2500 steps) on the bench, theta = 30
deg, seed 1, and times every ``controller(t, estimate, reference)`` call with
``time.perf_counter``; it prints median, p99 and max (microseconds) over all steps, the
fallback count, and the tracking figures of the pulling phase beside them, so the choice of
the default horizon rests on both. The configurations run side by side in one process, in an
interleaved order, so a noisy machine affects them alike; ratios to N = 20 are printed.
"""

from __future__ import annotations

import argparse
import gc
import platform
import statistics
import time

import numpy as np

from traction.control.base import Wrapper
from traction.plant import preset
from traction.reference import traction_profile
from traction.run import RigSpec, assemble
from traction.settings import override


class Timed(Wrapper):
    """Wraps a controller; records the wall time of every call."""

    def __init__(self, inner):
        super().__init__(inner)
        self.times: list[float] = []

    def __call__(self, t, est, ref):
        t0 = time.perf_counter()
        cmd = self.inner(t, est, ref)
        self.times.append(time.perf_counter() - t0)
        return cmd


def configs():
    """(name, N, spec): the PID and the MPC at three horizons, each the MPC's own QP (no
    backlash inverse around it: the step is what is timed)."""
    s = override(preset("bench"), {"forceps": {"theta_deg": 30.0}})
    base = RigSpec(plant=s, reference=traction_profile(), seed=1)
    out = [("pid", None, base.replace(controller="pid"))]
    for N in (10, 20, 40):
        # the osqp step (the Python MPC's own; solvers.py times the generated one against it)
        mpc = {"horizon": N, "backlash_lower_mm": 0.0, "backlash_upper_mm": 0.0, "solver": "osqp"}
        out.append(("mpc", N, base.replace(controller="mpc", mpc=mpc)))
    return s, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="runs per configuration")
    args = ap.parse_args()
    s, cfgs = configs()
    times = {(n, N): [] for n, N, _ in cfgs}
    tracking = {}
    fallbacks = {}
    for _ in range(args.repeats):
        for name, N, spec in cfgs:  # interleaved: each repeat visits every configuration
            rig = assemble(spec)
            rig.controller = ctrl = Timed(rig.controller)
            gc.collect()
            log = rig.run()
            times[(name, N)] += ctrl.times
            pull = log["t_s"] >= 8.0
            e_p = (log["Fp_target_N"] - log["Fp_est_N"])[pull]
            e_g = (log["Fg_target_N"] - log["Fg_est_N"])[pull]
            tracking[(name, N)] = (float(np.sqrt(np.mean(e_p**2))), float(np.abs(e_g).max()))
            fallbacks[(name, N)] = int(np.sum(log["ctrl_status"] != 0))
    print(
        f"controller step time, traction profile, theta 30 deg, 10 ms period; "
        f"python {platform.python_version()}, {platform.machine()}"
    )
    print(
        "| controller | N | steps | median (us) | p99 (us) | max (us) | median / N=20 | "
        "fallbacks | F_p RMS pull (N) | F_g max pull (N) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    ref = statistics.median(times[("mpc", 20)])
    for (name, N), ts in times.items():
        a = np.array(ts) * 1e6
        med = float(np.median(a))
        print(
            f"| {name} | {N or '-'} | {a.size} | {med:.0f} | {np.percentile(a, 99):.0f} | "
            f"{a.max():.0f} | {med / (ref * 1e6):.2f} | {fallbacks[(name, N)]} | "
            f"{tracking[(name, N)][0]:.4f} | {tracking[(name, N)][1]:.4f} |"
        )


if __name__ == "__main__":
    main()
