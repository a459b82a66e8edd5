"""Three ways to identify the tissue online, on the same runs: the choice behind tissue_id.py.

The identification study's no-cut runs (bench_kv, bench, chicken, beef; the PID and the MPC
in the loop) are replayed through

- ``viscoelastic``: the RLS of :mod:`traction.estimation.tissue_id` (the default),
- ``kelvin_voigt``: the first round's RLS, F_p = k_t d + c_t v + f0,
- ``ekf``: an extended Kalman filter on the strain-stiffening law's own parameters
  (k0, b, the rest position d0, c_t) and a Maxwell branch k_r (tau 2.5 s, as the RLS), the law
  taken from :mod:`traction.model.tissue` (the symbolic model: one definition) and its
  Jacobian by CasADi; random-walk parameters, measurement noise ``--ekf-sigma``,

each fed the observer's estimates (what a controller has) and the plant's true signals
(perfect sensing), each started from the nominal tissue off by +50 %
(``identification.PRIOR_ERROR``). Printed per run: seconds of pulling until k_t stays
within 10 % of the elastic tangent k0 e^{b d} ("-": never) and the median relative error
(from then, or over the pull).

    python benchmarks/identifiers.py            # about a minute on two cores
    python benchmarks/identifiers.py --json identifiers.json

Not a test: it compares designs on simulated runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import casadi as ca
import numpy as np

from traction.estimation import make_estimator
from traction.estimation.tissue_id import TissueID
from traction.model.tissue import StrainStiffening
from traction.plant import preset
from traction.runlog import measurements
from traction.studies import identification as ident
from traction.studies.base import run_specs


class LawEKF:
    """EKF on p = [k0, b, d0, c, k_r]: F = k0 (e^{b (d - d0)} - 1) / b + c v + k_r z."""

    def __init__(self, kt0: float, ct0: float, sigma_N: float, h: float = 0.01) -> None:
        d, v, z = ca.SX.sym("d"), ca.SX.sym("v"), ca.SX.sym("z")
        p = ca.SX.sym("p", 5)
        law = StrainStiffening()
        F = law.force(d - p[2], v, ca.vertcat(p[0], p[1], p[3])) + p[4] * z
        tangent = ca.jacobian(law.force(d - p[2], 0, ca.vertcat(p[0], p[1], 0)), d)
        self.f = ca.Function("ekf_law", [d, v, z, p], [F, ca.jacobian(F, p), tangent])
        self.kt0, self.ct0, self.R, self.h = kt0, ct0, sigma_N**2, h
        self.Q = np.diag([1e-8, 1e-6, 1e-6, 1e-8, 1e-8])
        self.p: np.ndarray | None = None
        self.z, self.v, self.d_prev, self.kt = 0.0, 0.0, None, kt0

    def update(self, Fp: float, dp: float, Fg: float) -> float:
        if not (math.isfinite(Fp) and math.isfinite(dp)) or Fg < 0.05:
            return self.kt
        if self.d_prev is not None:
            step = dp - self.d_prev
            self.z = math.exp(-self.h / 2.5) * self.z + step
            self.v += self.h / (0.05 + self.h) * (step / self.h - self.v)
        self.d_prev = dp
        if self.p is None:
            k = self.kt0
            self.p = np.array([k, 0.02, dp - Fp / k, self.ct0, 0.0])
            self.P = np.diag([(0.5 * k) ** 2, 0.3**2, 1.0, 0.02**2, (0.5 * k) ** 2])
        self.P = self.P + self.Q
        F, H, _ = self.f(dp, self.v, self.z, self.p)
        H = np.array(H).ravel()
        K = self.P @ H / (H @ self.P @ H + self.R)
        self.p = self.p + K * (Fp - float(F))
        self.P = self.P - np.outer(K, H @ self.P)
        self.p[0], self.p[1] = max(self.p[0], 1e-3), max(self.p[1], 1e-3)
        self.kt = float(self.f(dp, 0.0, 0.0, self.p)[2])
        return self.kt


def replay(run: dict, method: str, source: str, sigma_N: float) -> np.ndarray:
    if method != "ekf":
        return ident.identify(run, method, source)[0]
    tr = run["trace"]
    name, _, _, ov = ident.CASES[run["extra"]["case"]]
    params = preset(name).forceps.with_(theta_deg=run["theta_deg"])
    if "tissue" in ov:
        params = params.with_(kt_N_per_mm=ov["tissue"]["k0_N_per_mm"])
    off = 1.0 + ident.PRIOR_ERROR  # the same prior as the regressions'
    ekf = LawEKF(off * params.kt_N_per_mm, off * params.ct_N_s_per_mm, sigma_N)
    if source == "truth":
        rows = zip(tr["Fp_true_N"], tr["dp_true_mm"], tr["Fg_true_N"], strict=True)
        return np.array([ekf.update(*map(float, r)) for r in rows])
    est = make_estimator("observer", params)
    out = []
    for m in measurements(tr):
        e = est.update(m)
        out.append(ekf.update(e.Fp_N, e.dp_mm, e.Fg_N) if e.healthy else ekf.kt)
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--ekf-sigma", type=float, default=0.05, help="EKF force noise, N (0.05)")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    if not (math.isfinite(args.ekf_sigma) and args.ekf_sigma > 0):
        ap.error(f"--ekf-sigma {args.ekf_sigma}: must be a force noise > 0 N")
    if args.workers is not None and args.workers < 1:
        ap.error(f"--workers {args.workers}: must be >= 1")
    specs = [s for c in ("pid", "mpc") for s in ident.specs(c) if not s.extra["cut"]]
    runs = run_specs(specs, args.workers, progress=True, desc="identification runs")
    out: dict = {}
    print("| run | input | " + " | ".join(("viscoelastic", "kelvin_voigt", "ekf")) + " |")
    print("|---|---|---|---|---|")
    for spec, run in zip(specs, runs, strict=True):
        for source in ("estimate", "truth"):
            cells = []
            for method in ("viscoelastic", "kelvin_voigt", "ekf"):
                kt = replay(run, method, source, args.ekf_sigma)
                # (convergence and error only: the cut figures need the identifier's own cuts)
                f = ident.figures(run, kt, TissueID())
                f = {k: f[k] for k in ("kt_converge_s", "kt_rel_err")}
                out.setdefault(f"{spec.controller}/{run['label']}", {}).setdefault(source, {})[
                    method
                ] = f
                conv = "-" if f["kt_converge_s"] is None else f"{f['kt_converge_s']:.2f} s"
                cells.append(f"{conv}, {f['kt_rel_err']:.3f}")
            print(f"| {spec.controller} {run['label']} | {source} | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
