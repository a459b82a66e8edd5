"""The generated C step: same first moves as the Python (OSQP) MPC, its solver against
qpOASES, its symbolic QP against the numpy one, and refusal of stale or altered libraries."""

import ctypes
import json
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.mpc.condensed import CondensedQP, prediction
from tests.mpc.recorder import QPRecorder
from traction.control import ModeSchedule
from traction.control.base import Wrapper
from traction.model import grasp_ratio
from traction.mpc import MPC, STATUS_RESOLVED, MPCSettings
from traction.mpc.codegen import CodegenError, GeneratedStep, generate, symbolic
from traction.mpc.symbolic import zoh
from traction.plant import preset
from traction.reference import PiecewiseLinear, traction_profile
from traction.run import RigSpec, assemble
from traction.settings import override

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

#: tolerance on first moves, mm/s: the dual active-set solution is exact to rounding and
#: OSQP's is polished (exact on its active set), so both agree far below OSQP's eps (1e-4);
#: with the issue-13 move weights (30x) they differ by up to 7.4e-6 (measured): OSQP's polish
#: does not always succeed (issue 14), so its moves are only eps-accurate there
MOVE_TOL = 2e-5
CSRC = Path(__file__).resolve().parents[2] / "traction" / "mpc" / "csrc"


def bench30():
    return override(preset("bench_ideal"), {"forceps": {"theta_deg": 30.0}})


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("gen")
    generate(MPCSettings(), d)
    return d


@pytest.fixture(scope="module")
def recorded():
    """1000 loop steps of the Python MPC: grasp, then pull with the upper driver locked,
    then joint traction (every mode, jaw contact, move limits active)."""
    s = bench30()
    sched = ModeSchedule([(0.0, "grasp"), (3.0, "pull"), (5.0, "joint")])
    rig = assemble(
        RigSpec(s, "mpc", reference=traction_profile(), duration_s=10.0, seed=3, schedule=sched)
    )
    rig.controller = rec = QPRecorder(rig.controller)
    rig.run()
    assert len(rec.steps) == 1000
    return rec.steps


def test_equivalence_on_1000_recorded_steps(gen_dir, recorded):
    gen = GeneratedStep.load(gen_dir, MPCSettings())
    lim = MPCSettings().limits()
    moves, statuses = [], []
    recorded = [r for r in recorded if "x0" in r]
    assert len(recorded) >= 990
    for r in recorded:
        gen.set_recorded(r)
        statuses.append(gen.call())
        res = gen.result()
        np.testing.assert_allclose(res.y_hat, r["y_hat"], atol=1e-12)
        u = res.u
        # every hard limit held by the generated solution itself
        assert np.all(np.abs(u) <= r["u_bounds"][0] + 1e-9)
        assert np.all(np.abs(u - r["u_prev"]) <= r["du_bounds"][0] + 1e-9)
        U = res.z[:40].reshape(20, 2)
        assert np.all(np.abs(U) <= r["u_bounds"] + 1e-9)
        assert np.all(np.abs(np.diff(np.vstack([r["u_prev"], U]), axis=0)) <= lim.du_max + 1e-9)
        moves.append(u)
    _same_answers(statuses, moves, recorded)


def _same_answers(statuses, moves, recorded) -> None:
    """The same steps solved (the Python MPC's own answer or its Clarabel re-solve, status
    3) and, where solved, the same first moves within MOVE_TOL."""
    statuses = np.array(statuses)
    py_status = np.array([r["status"] for r in recorded])
    py_solved = np.isin(py_status, (0, STATUS_RESOLVED))
    assert np.array_equal(statuses == 0, py_solved)
    diff = np.abs(np.array(moves) - np.array([r["u"] for r in recorded]))[py_solved]
    assert diff.max() <= MOVE_TOL, f"max first-move difference {diff.max():.3g} mm/s"


def test_equivalence_with_the_grasp_limit_binding(tmp_path):
    """The safety case: F_g* = 0.2 N beyond a soft limit F_g <= 0.19 N, so the limit binds in
    the horizon of most steps (at least 100 of the 300 recorded); the generated library's
    first moves are the Python MPC's (OSQP checked, else Clarabel) there too."""
    s, ms = bench30(), MPCSettings(Fg_max_N=0.19)
    ref = PiecewiseLinear((0.0, 1.0, 1.5, 3.0), (0.0, 0.2, 0.2, 0.2), (0.0, 0.0, 0.0, 0.6))
    # the run's grasp limit: the supervisor's, and so the MPC's (one owner)
    spec = RigSpec(s, "mpc", reference=ref, duration_s=3.0, seed=3, supervisor={"Fg_max_N": 0.19})
    rig = assemble(spec)
    assert rig.controller.settings == ms
    rig.controller = rec = QPRecorder(rig.controller)
    rig.run()
    generate(ms, tmp_path)
    gen = GeneratedStep.load(tmp_path, ms)
    recorded = [r for r in rec.steps if "x0" in r]
    statuses, moves, binding = [], [], 0
    for r in recorded:
        gen.set_recorded(r)
        statuses.append(gen.call())
        res = gen.result()
        moves.append(res.u)
        binding += bool(res.Y_pred[:, 0].max() >= ms.Fg_max_N - 1e-3)
    assert len(recorded) == 300 and binding >= 100, binding
    _same_answers(statuses, moves, recorded)


class Shadow(Wrapper):
    """Runs the generated MPC in the loop and the Python one beside it on the same estimate,
    its state (last command, lag, disturbance) synced to the generated one's each step."""

    def __init__(self, gen, py):
        super().__init__(gen)
        self.gen, self.py, self.pairs = gen, py, []

    def __call__(self, t, est, ref):
        for k in ("u_prev", "v_hat", "d_hat", "mode", "Fp_hold", "dp_origins"):
            v = getattr(self.gen, k)
            setattr(self.py, k, v.copy() if isinstance(v, np.ndarray) else v)
        cg = self.gen(t, est, ref)
        cp = self.py(t, est, ref)
        self.pairs.append(
            (self.gen.status, self.py.status, cg.u1_mm_s - cp.u1_mm_s, cg.u2_mm_s - cp.u2_mm_s)
        )
        return cg

    def reset(self):
        self.gen.reset()
        self.py.reset()


def test_generated_mpc_in_the_loop_matches_osqp(gen_dir):
    """End to end in the loop (the C disturbance filter, mode changes, the lag state, the
    parameter vector): the Python MPC, fed the same estimates and state, commands the same."""
    s = bench30()
    sched = ModeSchedule([(0.0, "grasp"), (2.0, "pull"), (3.0, "joint")])
    gen = MPC(s.forceps, MPCSettings(solver="generated", generated_dir=str(gen_dir)), sched)
    py = MPC(s.forceps, MPCSettings(), sched)
    rig = assemble(RigSpec(s, "mpc", reference=traction_profile(), duration_s=5.0, seed=5))
    rig.controller = sh = Shadow(gen, py)
    rig.run()
    pairs = np.array(sh.pairs)
    assert len(pairs) == 500
    assert np.all(pairs[:, 0] == 0), "the generated MPC fell back"
    both = pairs[:, 1] == 0
    # OSQP may hit its iteration limit (cold start at the first step); the dual method is finite
    assert np.sum(~both) <= 5
    assert np.max(np.abs(pairs[both, 2:])) <= MOVE_TOL


def test_stale_or_altered_library_is_refused(gen_dir, tmp_path):
    d = tmp_path / "g"
    shutil.copytree(gen_dir, d)
    with pytest.raises(CodegenError, match=r"r_du1: built 600.0, asked 30.0"):
        GeneratedStep.load(d, MPCSettings(r_du1=30.0))
    with pytest.raises(CodegenError, match="horizon"):
        GeneratedStep.load(d, MPCSettings(horizon=10))
    # run-time settings (output weights, disturbance filter, drivers' limits) are accepted
    GeneratedStep.load(d, MPCSettings(q_Fg=1.0, dist_q_N2=1e-3, v1_max_mm_s=10.0))
    m = json.loads((d / "manifest.json").read_text())
    m["fingerprint"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CodegenError, match="stale"):
        GeneratedStep.load(d, MPCSettings())
    # a copy never loaded (rewriting a mapped library in place would corrupt this process)
    d2 = tmp_path / "g2"
    shutil.copytree(gen_dir, d2)
    lib = d2 / "libtraction_mpc.so"
    lib.write_bytes(lib.read_bytes() + b"\0")
    with pytest.raises(CodegenError, match="changed after it was built"):
        GeneratedStep.load(d2, MPCSettings())
    with pytest.raises(CodegenError, match="no generated MPC"):
        GeneratedStep.load(tmp_path / "nowhere", MPCSettings())
    with pytest.raises(CodegenError, match="no generated MPC"):
        MPC(bench30().forceps, MPCSettings(solver="generated", generated_dir=str(tmp_path)))


def test_symbolic_qp_equals_the_numpy_condensed_qp():
    s = bench30()
    ms = MPCSettings()
    sym = symbolic(ms)
    mpc = MPC(s.forceps, ms)
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=4)
    u_prev = rng.normal(size=2)
    p = sym.model.param_vector(s.forceps, (0.3, 0.01))
    Q = np.array([ms.q_Fg, ms.q_Fp])
    H, At, Phi, F, Edp, D = (np.array(v) for v in sym.matrices(p, x0, u_prev, Q))
    lin = sym.model.linearize(s.forceps, (0.3, 0.01), x0, u_prev).discretize(ms.period_s)
    pred = prediction(lin.A, lin.B, lin.C, lin.D, 20)
    cq = CondensedQP(20, grasp_ratio(s.forceps), nx=4)
    mpc.contact = True  # the jaws hold: both forces weighted, as Q above
    w = mpc.weights()
    P, A = cq.matrices(pred, w)
    P = P.toarray()
    np.testing.assert_allclose(H, P + np.triu(P, 1).T, rtol=1e-10, atol=1e-9)
    perm = list(range(80)) + [80 + 5 * j + k for k in range(5) for j in range(20)]
    perm += list(range(180, 187))
    np.testing.assert_allclose(At.T, A.toarray()[perm], rtol=1e-10, atol=1e-12)
    refs = rng.uniform(0, 1, (20, 2))
    ub = np.tile(ms.u_max, (20, 1))
    dub = np.tile(ms.du_max, (20, 1))
    y_hat, dpo = rng.normal(size=2), (0.5, -0.2)
    args = (p, x0, u_prev, y_hat, refs.ravel(), ub.ravel(), dub.ravel(), dpo, Q, Phi, F, Edp, D)
    g, lo, hi, _ = (np.array(v).ravel() for v in sym.vectors(*args))
    q, lc, uc, _ = cq.vectors(pred, w, ms.limits(), y_hat, x0, u_prev, refs, lin.D, ub, dpo)
    np.testing.assert_allclose(g, q, rtol=1e-10, atol=1e-9)
    lc, uc = np.where(np.isinf(lc), -1e20, lc)[perm], np.where(np.isinf(uc), 1e20, uc)[perm]
    np.testing.assert_allclose(lo, lc, atol=1e-12)
    np.testing.assert_allclose(hi, uc, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(-3, 2), st.integers(0, 2**31 - 1))
def test_zoh_series_equals_expm(log_scale, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4)) * 10.0**log_scale
    B = rng.normal(size=(4, 2))
    Am, Bm = ca.MX.sym("A", 4, 4), ca.MX.sym("B", 4, 2)
    f = ca.Function("f", [Am, Bm], list(zoh(Am, Bm, 0.01)))
    Ad, Bd = (np.array(v) for v in f(A, B))
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4:] = A, B
    E = scipy.linalg.expm(M * 0.01)
    np.testing.assert_allclose(Ad, E[:4, :4], rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(Bd, E[:4, 4:], rtol=1e-11, atol=1e-13)


# ------------------------------------------------------------------ the QP solver itself
HARNESS = r"""
#include "qp_dual.c"
int qpd_test(int n, int m, const double *H, const double *g, const double *At,
             const double *lo, const double *hi, double *x, double *lam, int *iter,
             double *w, int *iw, double *J0, double *Lw, double *rn) {
    int st = qpd_factor(n, H, J0, Lw);
    if (st) return st;
    qpd_row_norms(n, m, At, rn);
    return qpd_solve(n, m, J0, J0, Lw, iw, 0, g, At, rn, lo, hi, 1e-10, 1000, x, lam, iter,
                     w, iw);
}
"""


@pytest.fixture(scope="module")
def qpd(tmp_path_factory):
    d = tmp_path_factory.mktemp("qpd")
    (d / "harness.c").write_text(HARNESS)
    lib = d / "libqpd.so"
    subprocess.run(
        ["cc", "-O2", "-fPIC", "-shared", "-I", str(CSRC), "-o", str(lib), "harness.c", "-lm"],
        cwd=d,
        check=True,
    )
    L = ctypes.CDLL(str(lib))
    L.qpd_test.restype = ctypes.c_int

    def solve(H, g, A, lo, hi):
        n, m = len(g), len(lo)
        x, lam = np.zeros(n), np.zeros(m)
        it = ctypes.c_int(0)
        w = np.zeros(2 * n * n + 6 * n)
        iw = np.zeros(n, dtype=np.intc)
        J0, Lw, rn = np.zeros(n * n), np.zeros(n * n), np.zeros(m)
        arrs = [np.asfortranarray(H).ravel(order="F"), g, np.ascontiguousarray(A).ravel(), lo, hi]
        ptr = [a.ctypes.data_as(ctypes.c_void_p) for a in arrs]
        st_ = L.qpd_test(
            n, m, *ptr,
            x.ctypes.data_as(ctypes.c_void_p), lam.ctypes.data_as(ctypes.c_void_p),
            ctypes.byref(it), w.ctypes.data_as(ctypes.c_void_p),
            iw.ctypes.data_as(ctypes.c_void_p), J0.ctypes.data_as(ctypes.c_void_p),
            Lw.ctypes.data_as(ctypes.c_void_p), rn.ctypes.data_as(ctypes.c_void_p),
        )  # fmt: skip
        return st_, x, lam

    return solve


def qpoases(H, g, A, lo, hi):
    S = ca.conic(
        "S",
        "qpoases",
        {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
        {"printLevel": "none", "error_on_fail": False, "nWSR": 100000},
    )
    sol = S(
        h=H, g=g, a=A, lba=np.where(lo < -1e19, -np.inf, lo), uba=np.where(hi > 1e19, np.inf, hi)
    )
    return S.stats()["success"], np.array(sol["x"]).ravel()


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(0, 30), st.integers(0, 2**31 - 1))
def test_dual_active_set_matches_qpoases(qpd, n, m, seed):
    rng = np.random.default_rng(seed)
    B = rng.normal(size=(n, n))
    H = B @ B.T + 0.1 * np.eye(n)
    g = rng.normal(size=n) * 5
    A = rng.normal(size=(m, n))
    x_feas = rng.normal(size=n)  # a point inside every bound: the QP is feasible
    ax = A @ x_feas
    lo = ax - rng.uniform(0, 1, m)
    hi = ax + rng.uniform(0, 1, m)
    lo[rng.random(m) < 0.3] = -1e20  # some sides absent
    hi[rng.random(m) < 0.3] = 1e20
    status, x, lam = qpd(H, g, A, lo, hi)
    ok, x_ref = qpoases(H, g, A, lo, hi)
    assert ok and status == 0
    np.testing.assert_allclose(x, x_ref, atol=1e-6 * (1 + np.abs(x_ref).max()))
    # KKT: stationarity with the returned multipliers, feasibility, complementarity
    np.testing.assert_allclose(H @ x + g, A.T @ lam, atol=1e-7 * (1 + np.abs(g).max()))
    assert np.all(A @ x >= lo - 1e-8) and np.all(A @ x <= hi + 1e-8)
    act_lo, act_hi = lam > 1e-9, lam < -1e-9
    np.testing.assert_allclose((A @ x)[act_lo], lo[act_lo], atol=1e-7)
    np.testing.assert_allclose((A @ x)[act_hi], hi[act_hi], atol=1e-7)


def test_dual_active_set_reports_infeasible_and_nonconvex(qpd):
    H = np.eye(2)
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    st_, _, _ = qpd(H, np.zeros(2), A, np.array([1.0, -1e20]), np.array([1e20, 0.0]))
    assert st_ == 2  # x0 >= 1 and x0 <= 0
    st_, _, _ = qpd(np.diag([1.0, -1.0]), np.zeros(2), A, np.zeros(2), np.ones(2))
    assert st_ == 3


def test_generated_step_refuses_nonfinite_input(gen_dir):
    gen = GeneratedStep.load(gen_dir, MPCSettings())
    gen.inp[:] = 0.0
    gen.set("p", symbolic(MPCSettings()).model.param_vector(bench30().forceps))
    gen.set("u_bounds", np.ones(40))
    gen.set("du_bounds", np.ones(40))
    gen.set("y_meas", [np.nan, 0.0])
    assert gen.call() == 4
    assert gen.result().status == 4


def test_a_library_built_for_other_limits_is_refused_when_the_run_is_assembled(gen_dir):
    """One owner: the run's supervisor limit (0.5 N) is the MPC's, so a library compiled for
    the default 1.0 N is refused, naming both values; the same run with the default loads."""
    mpc = {"solver": "generated", "generated_dir": str(gen_dir)}
    spec = RigSpec(bench30(), "mpc", mpc=mpc)
    assert assemble(spec).controller.settings.solver == "generated"
    with pytest.raises(CodegenError, match=r"Fg_max_N: built 1\.0, asked 0\.5"):
        assemble(spec.replace(supervisor={"Fg_max_N": 0.5}))
