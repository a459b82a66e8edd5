"""One MPC step, five ways, on the same recorded inputs: generated C, osqp, DAQP, CasADi qpsol,
do-mpc.

Run as a script: ``python benchmarks/solvers.py [--steps 1000] [--json PATH]``. It records the
Python MPC's QP inputs over the traction profile on the bench (theta = 30 deg, seed 1, 10 ms,
N = 20 unless ``--horizon``), then replays the same steps to each solver, timing each call
with ``time.perf_counter`` (GC off). The solvers take turns in blocks of ``--block`` steps
(each solver's own sequence stays in order, for its warm start), so machine noise falls on
all alike while each runs with its own data in cache, as it would in a loop. What one "step"
is, for each:

* ``generated``: ``traction codegen``'s library called from Python through ctypes: the
  inputs copied in, then one C call (disturbance filter, QP data from the model, dense dual
  active-set solve). Built into a temporary folder first.
* ``osqp``: what the Python MPC does per step: the sparse QP's vectors in numpy, then
  ``update`` and ``solve`` of the osqp package (warm-started, polished). ``osqp_solve_only``
  is the ``update`` + ``solve`` part alone, for reference.
* ``daqp``: DAQP (``pip install daqp``; C, a dual active-set method like the generated
  step's own solver, used inside acados) on the condensed QP the generated step builds, from
  numpy; ``daqp_solve_only`` is its solve alone (cold started).
* ``casadi_qpsol``: the same sparse QP through ``casadi.qpsol`` with ``qrqp`` (CasADi's own,
  code-generatable active-set solver), the vectors as in ``osqp``, warm-started with the
  previous solution and multipliers.
* ``do_mpc``: do-mpc's ``make_step`` (IPOPT) on the same linear model, weights, input bounds
  and soft force limits. Its formulation differs where do-mpc has no counterpart (the move
  limits are a penalty only, costs on x_0..x_N rather than y_1..y_N), so its moves differ; the
  table shows by how much. Needs ``pip install do-mpc`` (a benchmark-only extra:
  ``pip install .[bench]``); without it the row is skipped with a note.

The table's last column is the largest difference of each solver's first move from the
Python MPC's recorded one.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from traction.control import ModeSchedule
from traction.model import grasp_ratio
from traction.mpc import MPCSettings
from traction.mpc.codegen import GeneratedStep, generate
from traction.mpc.qp import SparseQP
from traction.plant import preset
from traction.reference import traction_profile
from traction.run import RigSpec, assemble
from traction.settings import override


def record(settings: MPCSettings, plant_settings):
    rig = assemble(
        RigSpec(
            plant=plant_settings,
            controller="mpc",
            reference=traction_profile(),
            duration_s=25.0,
            seed=1,
            schedule=ModeSchedule.constant("joint"),
            # the settings' own dead band (none by default): the MPC's QP, not the inverse
            mpc={
                "backlash_lower_mm": settings.backlash_lower_mm,
                "backlash_upper_mm": settings.backlash_upper_mm,
                **changed(settings),
            },
        )
    )
    mpc = rig.controller
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests/
    from tests.mpc.recorder import QPRecorder

    rig.controller = rec = QPRecorder(mpc)
    rig.run()
    return [q for q in rec.steps if "x0" in q and q["status"] == 0], mpc


def changed(settings: MPCSettings) -> dict:
    """The MPC settings that differ from the defaults (what a RigSpec's ``mpc`` holds)."""
    base = MPCSettings()
    return {
        f.name: getattr(settings, f.name)
        for f in dataclasses.fields(settings)
        if getattr(settings, f.name) != getattr(base, f.name)
    }


def generated_solver(settings, folder):
    generate(settings, folder)
    gen = GeneratedStep.load(folder, settings)

    def step(r):
        gen.set_recorded(r)
        gen.call()
        return gen.out[:2]

    return step


def osqp_solvers(settings, mpc, r0):
    qp = SparseQP(settings.horizon, mpc.G, nx=mpc.model.nx)
    lim = settings.limits()
    P, A = qp.matrices(r0["model"], r0["weights"])

    def vectors(r):
        return qp.vectors(
            r["model"], r["weights"], lim, r["y_hat"], r["x0"], r["u_prev"], r["refs"],
            r["u_bounds"], r["dp_origins"], r["du_bounds"],
        )  # fmt: skip

    def make():
        s = osqp.OSQP()
        q, lo, hi = vectors(r0)
        s.setup(
            P, q, A, lo, hi, verbose=False, polishing=settings.polish, eps_abs=settings.eps_abs,
            eps_rel=settings.eps_rel, max_iter=settings.max_iter, warm_starting=True,
        )  # fmt: skip
        return s

    full, only = make(), make()
    cache = {}

    def step_full(r):
        q, lo, hi = vectors(r)
        full.update(q=q, l=lo, u=hi)
        return full.solve(raise_error=False).x[:2]

    def prepare_only(r):  # the data, outside the timed call
        cache["v"] = vectors(r)

    def step_only(r):
        q, lo, hi = cache["v"]
        only.update(q=q, l=lo, u=hi)
        return only.solve(raise_error=False).x[:2]

    return step_full, (prepare_only, step_only), qp, P, A, vectors


def casadi_solver(qp, P, A, vectors):
    """``casadi.qpsol`` with qrqp: x'Hx/2 + q'x subject to lo <= A x <= hi, q a parameter."""

    def sparse_dm(M):
        M = sp.csc_matrix(M)
        pattern = ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())
        return ca.DM(pattern, M.data)

    Pd = P.toarray()
    H = sparse_dm(np.triu(Pd) + np.triu(Pd, 1).T)
    Ad = sparse_dm(A)
    x = ca.MX.sym("x", qp.nz)
    q = ca.MX.sym("q", qp.nz)
    prob = {"x": x, "p": q, "f": 0.5 * ca.bilin(H, x, x) + ca.dot(q, x), "g": ca.mtimes(Ad, x)}
    S = ca.qpsol(
        "S", "qrqp", prob,
        {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False,
         "max_iter": 1000},
    )  # fmt: skip
    warm = {}

    def step(r):
        qv, lo, hi = vectors(r)
        sol = S(p=qv, lbg=lo, ubg=hi, **warm)
        warm.update(x0=sol["x"], lam_g0=sol["lam_g"], lam_x0=sol["lam_x"])
        return np.array(sol["x"]).ravel()[:2]

    return step


def daqp_solvers(settings, mpc):
    """DAQP (a dual active-set QP solver in C, the family of the generated step's solver) on
    the condensed QP the generated step builds: ``daqp`` times the numpy condensing and the
    solve, ``daqp_solve_only`` the solve alone (cold: its Python interface takes no warm
    start but an active-set guess, not used here). ``failures`` counts non-optimal exits."""
    try:
        import daqp
    except ImportError:
        return None, None, "daqp not installed (pip install '.[bench]')"
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests/
    from tests.mpc.condensed import CondensedQP, prediction

    lim = settings.limits()
    N = settings.horizon
    cq = CondensedQP(N, mpc.G, nx=mpc.model.nx)
    cache, failures = {}, {"n": 0}
    big = 1e30  # DAQP's "no bound"

    def data(r):
        Ad, Bd, C, D = r["model"]
        pred = prediction(Ad, Bd, C, D, N)
        w = r["weights"]
        P, A = cq._dense(pred, w.Q, w.R, w.W, w.rho2)
        q, lo, hi, _ = cq.vectors(
            pred, w, lim, r["y_hat"], r["x0"], r["u_prev"], r["refs"], D, r["u_bounds"],
            r["dp_origins"], r["du_bounds"],
        )  # fmt: skip
        return P, q, A, np.clip(hi, -big, big), np.clip(lo, -big, big)

    def solve(d):
        x, _, flag, _ = daqp.solve(*d)
        if flag != 1:
            failures["n"] += 1
        return np.asarray(x)[:2]

    def step_full(r):
        return solve(data(r))

    def prepare_only(r):
        cache["d"] = data(r)

    def step_only(r):
        return solve(cache["d"])

    return (step_full, prepare_only, step_only), failures, None


def do_mpc_solver(settings, mpc, r0):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc
    except ImportError:
        return None, "do-mpc not installed (pip install do-mpc)"
    Ad, Bd, C, D = r0["model"]
    N, n = settings.horizon, Ad.shape[0]
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", (n, 1))
    u = model.set_variable("_u", "u", (2, 1))
    ref = model.set_variable("_tvp", "ref", (2, 1))
    c = model.set_variable("_tvp", "c", (2, 1))  # y = C x + D u_prev + c, c fixed per solve
    model.set_rhs("x", ca.mtimes(ca.DM(Ad), x) + ca.mtimes(ca.DM(Bd), u))
    model.setup()
    x, ref, c = model.x["x"], model.tvp["ref"], model.tvp["c"]
    y = ca.mtimes(ca.DM(C), x) + c
    m = do_mpc.controller.MPC(model)
    m.settings.n_horizon = N
    m.settings.t_step = settings.dt_pred_s
    m.settings.store_full_solution = False
    m.settings.supress_ipopt_output()
    e = y - ref
    cost = settings.q_Fg * e[0] ** 2 + settings.q_Fp * e[1] ** 2
    m.set_objective(lterm=cost, mterm=cost)
    m.set_rterm(u=np.array([settings.r_du1, settings.r_du2]))
    m.bounds["lower", "_u", "u"] = -settings.u_max
    m.bounds["upper", "_u", "u"] = settings.u_max
    G = mpc.G
    rho = settings.rho1
    m.set_nl_cons("Fg_hi", y[0], ub=settings.Fg_max_N, soft_constraint=True, penalty_term_cons=rho)
    m.set_nl_cons("Fg_lo", -y[0], ub=0.0, soft_constraint=True, penalty_term_cons=rho)
    m.set_nl_cons("Fp_hi", y[1], ub=settings.Fp_max_N, soft_constraint=True, penalty_term_cons=rho)
    fs = y[0] / G - y[1]
    m.set_nl_cons("Fs_hi", fs, ub=settings.Fs_max_N, soft_constraint=True, penalty_term_cons=rho)
    m.set_nl_cons("Fs_lo", -fs, ub=-settings.Fs_min_N, soft_constraint=True, penalty_term_cons=rho)
    tvp = m.get_tvp_template()
    cur = {"refs": r0["refs"], "c": np.zeros(2)}

    def tvp_fun(_t):
        for k in range(N + 1):
            tvp["_tvp", k, "ref"] = cur["refs"][min(k, N - 1)]
            tvp["_tvp", k, "c"] = cur["c"]
        return tvp

    m.set_tvp_fun(tvp_fun)
    m.setup()
    started = {}

    def step(r):
        cur["refs"] = r["refs"]
        cur["c"] = r["y_hat"] - C @ r["x0"] - D @ r["u_prev"]
        x0 = np.asarray(r["x0"]).reshape(-1, 1)
        if not started:
            m.x0 = x0
            m.set_initial_guess()
            started["yes"] = True
        m.u0 = np.asarray(r["u_prev"]).reshape(-1, 1)
        return np.asarray(m.make_step(x0)).ravel()

    return step, ""


def stats(ts):
    a = np.asarray(ts) * 1e6
    return {
        "median_us": float(statistics.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="recorded steps replayed")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--block", type=int, default=50, help="steps per solver per round")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    ps = override(preset("bench"), {"forceps": {"theta_deg": 30.0}})
    settings = MPCSettings(horizon=args.horizon, solver="osqp")  # the recording: Python's
    steps, mpc = record(settings, ps)
    start = max(0, (len(steps) - args.steps) // 2)
    steps = steps[start : start + args.steps]
    r0 = steps[0]
    assert grasp_ratio(ps.forceps) == mpc.G
    with tempfile.TemporaryDirectory() as tmp:
        solvers = {"generated": generated_solver(settings, tmp)}
        full, (prep_only, only), qp, P, A, vectors = osqp_solvers(settings, mpc, r0)
        solvers["osqp"] = full
        solvers["osqp_solve_only"] = only
        prep = {"osqp_solve_only": prep_only}
        dq, dq_fail, dq_note = daqp_solvers(settings, mpc)
        if dq is not None:
            solvers["daqp"], prep["daqp_solve_only"], solvers["daqp_solve_only"] = dq
        solvers["casadi_qpsol"] = casadi_solver(qp, P, A, vectors)
        dm, note = do_mpc_solver(settings, mpc, r0)
        if dm is not None:
            solvers["do_mpc"] = dm
        times = {k: [] for k in solvers}
        diffs = {k: 0.0 for k in solvers}
        gc.collect()
        gc.disable()
        try:  # round robin over blocks of steps: noise is shared, caches stay each solver's
            for b in range(0, len(steps), args.block):
                for name, f in solvers.items():
                    for r in steps[b : b + args.block]:
                        if name in prep:
                            prep[name](r)
                        t0 = time.perf_counter()
                        u = f(r)
                        times[name].append(time.perf_counter() - t0)
                        d = float(np.max(np.abs(np.asarray(u) - r["u"])))
                        diffs[name] = max(diffs[name], d)
        finally:
            gc.enable()
    figs = {k: stats(v) for k, v in times.items()}
    g = figs["generated"]["median_us"]
    print(
        f"MPC step, N = {args.horizon}, {len(steps)} recorded steps of the traction profile "
        f"(bench, theta 30 deg); python {platform.python_version()}, {platform.machine()}, "
        f"osqp {osqp.__version__}, casadi {ca.__version__}"
    )
    print(
        "| solver | median (us) | p99 (us) | max (us) | median / generated | "
        "max first-move difference from the Python MPC (mm/s) |"
    )
    print("|---|---|---|---|---|---|")
    for k, v in figs.items():
        print(
            f"| {k} | {v['median_us']:.1f} | {v['p99_us']:.1f} | {v['max_us']:.1f} | "
            f"{v['median_us'] / g:.1f} | {diffs[k]:.2g} |"
        )
    if note:
        print(f"do_mpc: skipped: {note}")
    if dq_note:
        print(f"daqp: skipped: {dq_note}")
    elif dq_fail["n"]:
        print(f"daqp: {dq_fail['n']} of {2 * len(steps)} solves not optimal")
    if args.json:
        out = {
            "N": args.horizon,
            "steps": len(steps),
            "solvers": figs,
            "ratios_to_generated": {k: v["median_us"] / g for k, v in figs.items()},
            "max_first_move_difference_mm_s": diffs,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
