"""OSQP's answers, as the MPC uses them, against an interior-point solver (Clarabel).

Closed loop on the bench at theta = 10 deg with the spring's soft limit at F_s <= 4.5 N, so
the soft limits bind while the grasp builds (the safety case, where OSQP's polish fails and
its unpolished answer sat up to 4e-4 mm/s beyond a bound): every QP the MPC solved is solved
again by Clarabel, a solver of another family, and the first moves the MPC used compared.
OSQP's own answers (status 0: polished, every row within 1e-5) are the independent case; an
answer that failed that check was re-solved by the MPC (status 3, by Clarabel itself), so
for those the test checks only that the check fired and the re-solve was used.
"""

import dataclasses

import clarabel
import numpy as np
import scipy.sparse as sp

from traction.control.base import Wrapper
from traction.control.modes import ModeSchedule
from traction.estimation import make_estimator
from traction.mpc.controller import STATUS_OK, STATUS_RESOLVED
from traction.mpc.qp import NS, OUT_ROWS
from traction.plant import SimulatedPlant, preset
from traction.reference import traction_profile
from traction.registry import make_controller
from traction.run.loop import run_closed_loop


class Recorder(Wrapper):
    """Keeps each step's QP (rebuilt from the MPC's recorded inputs) and its answer."""

    def __init__(self, inner, mpc):
        super().__init__(inner)
        self.mpc, self.steps = mpc, []

    def __call__(self, t, est, ref):
        cmd = self.inner(t, est, ref)
        m = self.mpc
        if m.status in (STATUS_OK, STATUS_RESOLVED) and m.solution is not None:
            qp = m.last_qp
            P, A = m.qp.matrices(qp["model"], qp["weights"])
            q, lo, hi = m.qp.vectors(
                qp["model"],
                qp["weights"],
                m.limits,
                qp["y_hat"],
                qp["x0"],
                qp["u_prev"],
                qp["refs"],
                qp["u_bounds"],
                qp["dp_origins"],
                qp["du_bounds"],
            )
            self.steps.append((P, q, A, lo, hi, m.solution.copy(), m.status))
        return cmd


def clarabel_solve(P, q, A, lo, hi):
    """min 1/2 z'Pz + q'z, lo <= Az <= hi, as Clarabel's Az + s = b, s in cones. (Written
    apart from traction.mpc.qp.solve_interior_point on purpose: the reference must not share
    the code it checks.)"""
    P = sp.triu(sp.csc_matrix(P)).tocsc()
    A = sp.csr_matrix(A)
    eq = np.isfinite(lo) & np.isfinite(hi) & (lo == hi)
    up = np.isfinite(hi) & ~eq
    dn = np.isfinite(lo) & ~eq
    Acl = sp.vstack([A[eq], A[up], -A[dn]]).tocsc()
    b = np.concatenate([hi[eq], hi[up], -lo[dn]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + dn.sum()))]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(P, q, Acl, b, cones, s).solve()
    assert str(sol.status) == "Solved", sol.status
    return np.asarray(sol.x)


def test_first_moves_agree_with_an_interior_point_solver_with_the_soft_limits_binding():
    s = preset("bench")
    s = dataclasses.replace(s, forceps=dataclasses.replace(s.forceps, theta_deg=10.0))
    ctrl = make_controller("mpc", s.forceps, s.period_s, ModeSchedule.constant("joint"), plant=s)
    mpc = getattr(ctrl, "inner", ctrl)
    mpc.settings = dataclasses.replace(mpc.settings, Fs_max_N=4.5)
    mpc.limits = mpc.settings.limits()
    rec = Recorder(ctrl, mpc)
    est = make_estimator("observer", s.forceps)
    # the limits bind from about 4.4 s (the grasp near F_s's limit) on: 6.5 s hold 200 such QPs
    run_closed_loop(SimulatedPlant(s, seed=1), est, rec, traction_profile(), 6.5, seed=1)
    N = mpc.settings.horizon
    out0 = mpc.qp.ndyn + 4 * N
    binding, worst, resolved = 0, 0.0, 0  # worst: over OSQP's own answers
    for P, q, A, lo, hi, z, status in rec.steps:
        ref = clarabel_solve(P, q, A, lo, hi)
        Az = A @ ref
        soft = slice(out0, out0 + len(OUT_ROWS) * N)
        at_bound = np.minimum(np.abs(Az[soft] - hi[soft]), np.abs(Az[soft] - lo[soft])) < 1e-6
        if at_bound.any() or (ref[-NS:] > 1e-7).any():
            binding += 1
        if status == STATUS_OK:
            worst = max(worst, float(np.max(np.abs(z[:2] - ref[:2]))))
        else:
            resolved += 1
    assert binding >= 100, binding  # the case this test is for
    assert worst <= 1e-4, worst  # mm/s: the tolerance, held with the limits binding
    assert resolved > 0  # the check fired (its polish failed) and the re-solve was used
