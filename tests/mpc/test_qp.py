"""The MPC's QP: hand-built small case, and the sparse form against the condensed one."""

import numpy as np
import pytest

from tests.mpc.condensed import CondensedQP, prediction
from traction.mpc.qp import NS, Limits, SparseQP, Weights, move_matrix

T = 0.1
B = np.array([[1.0, 1.0], [1.0, 0.0]])
C = np.array([[2.0, -1.0], [1.0, 0.0]])
D = np.array([[0.1, 0.1], [0.2, 0.2]])


def test_prediction_and_move_matrices_by_hand_N2():
    Phi, Psi, F, E = prediction(np.eye(2), T * B, C, D, 2)
    # C Bd = 0.1 [[1, 2], [1, 1]];  C Bd + D = [[0.2, 0.3], [0.3, 0.3]]
    want = np.array(
        [[0.2, 0.3, 0.0, 0.0], [0.3, 0.3, 0.0, 0.0], [0.1, 0.2, 0.2, 0.3], [0.1, 0.1, 0.3, 0.3]]
    )
    np.testing.assert_allclose(Phi, want, atol=1e-15)
    np.testing.assert_allclose(
        Psi, [[0.1, 0.1, 0, 0], [0.1, 0, 0, 0], [0.1, 0.1, 0.1, 0.1], [0.1, 0, 0.1, 0]], atol=1e-15
    )
    np.testing.assert_allclose(F, 0.0)  # A = 0: no free response
    np.testing.assert_allclose(E, 0.0)
    np.testing.assert_array_equal(
        move_matrix(2), [[1, 0, 0, 0], [0, 1, 0, 0], [-1, 0, 1, 0], [0, -1, 0, 1]]
    )


def test_condensed_qp_by_hand_N2():
    qp = CondensedQP(2, G=0.5)
    pred = prediction(np.eye(2), T * B, C, D, 2)
    w = Weights(
        Q=np.array([1.0, 1.0]), R=np.array([0.0, 0.0]), W=np.array([0.0, 0.0]), rho1=10.0, rho2=0.5
    )
    P, A = qp.matrices(pred, w)
    Phi = pred[0]
    Pd = P.toarray()
    np.testing.assert_allclose(Pd[:4, :4], np.triu(2 * Phi.T @ Phi), atol=1e-14)
    np.testing.assert_allclose(np.diag(Pd)[4:], 2 * 0.5)
    lim = Limits(np.array([5.0, 3.0]), np.array([1.0, 0.5]), 1.0, 2.0, 0.0, 5.0, 20.0, 30.0)
    y_hat, x0, u_prev = np.array([0.3, 0.5]), np.array([1.0, 0.5]), np.array([0.2, -0.1])
    refs = np.array([[0.4, 0.6], [0.5, 0.7]])
    q, lo, hi, Y0 = qp.vectors(
        pred, w, lim, y_hat, x0, u_prev, refs, D, np.tile(lim.u_max, (2, 1)), (0.0, 0.0)
    )
    np.testing.assert_allclose(Y0, np.tile(y_hat - D @ u_prev, 2))
    np.testing.assert_allclose(q[:4], 2 * Phi.T @ (Y0 - refs.ravel()))
    np.testing.assert_allclose(q[4:], 10.0)
    Ad = A.toarray()
    # rows: 4 bounds, 4 moves, then per step F_g, F_p, F_s, dp_inc, dp_tot; then 7 slacks
    np.testing.assert_allclose(lo[:4], [-5, -3, -5, -3])
    np.testing.assert_allclose(lo[4:8], [0.2 - 1.0, -0.1 - 0.5, -1.0, -0.5])
    np.testing.assert_allclose(hi[4:8], [0.2 + 1.0, -0.1 + 0.5, 1.0, 0.5])
    r = 8  # F_g row of step 1: Phi_g U + s_low - s_high in [-Y0_g, F_g_max - Y0_g]
    np.testing.assert_allclose(Ad[r, :4], Phi[0])
    assert (Ad[r, 4], Ad[r, 5]) == (1.0, -1.0)
    assert (lo[r], hi[r]) == pytest.approx((-Y0[0], 1.0 - Y0[0]))
    np.testing.assert_allclose(Ad[r + 2, :4], Phi[0] / 0.5 - Phi[1])  # F_s = F_g/G - F_p
    assert A.shape == (8 + 10 + NS, 4 + NS)


def test_sparse_and_condensed_forms_are_the_same_problem():
    """For any U, the sparse objective (with X from the dynamics) minus the condensed one is a
    constant, and every constraint row has the same slack from its bounds."""
    rng = np.random.default_rng(3)
    N, G = 6, 0.08
    Ad = np.eye(2)
    Bd, Cm, Dm = 0.01 * B, rng.random((2, 2)), 0.01 * rng.random((2, 2))
    w = Weights(np.array([4e4, 1e4]), np.array([20.0, 50.0]), np.array([1e-4, 1e-4]), 1e4, 1.0)
    lim = Limits(np.array([25.0, 5.0]), np.array([4.0, 4.0]), 1.0, 3.0, 0.0, 5.0, 20.0, 30.0)
    args = dict(
        y_hat=np.array([0.2, 1.1]),
        x0=np.array([4.0, 3.2]),
        u_prev=np.array([1.0, -0.3]),
        refs=rng.random((N, 2)),
        u_bounds=np.tile(lim.u_max, (N, 1)),
        dp_origins=(1.0, 0.0),
    )
    cq, sq = CondensedQP(N, G), SparseQP(N, G)
    pred = prediction(Ad, Bd, Cm, Dm, N)
    Pc, Ac = cq.matrices(pred, w)
    qc, lc, uc, _ = cq.vectors(pred, w, lim, D=Dm, **args)
    Ps, As = sq.matrices((Ad, Bd, Cm, Dm), w)
    qs, ls, us = sq.vectors((Ad, Bd, Cm, Dm), w, lim, **args)

    def obj(P, q, z):
        Pf = P.toarray()
        Pf = Pf + np.triu(Pf, 1).T
        return 0.5 * z @ Pf @ z + q @ z

    vals = []
    for _ in range(4):
        U, S = rng.normal(size=2 * N), rng.random(NS)
        X = np.tile(args["x0"], N) + pred[1] @ U
        zc, zs = np.concatenate([U, S]), np.concatenate([U, X, S])
        vals.append(obj(Ps, qs, zs) - obj(Pc, qc, zc))
        rc, rs = Ac @ zc, As @ zs
        np.testing.assert_allclose(rs[: 2 * N], ls[: 2 * N], atol=1e-12)  # dynamics hold
        np.testing.assert_allclose(rs[2 * N :] - ls[2 * N :], rc - lc, atol=1e-9)
        np.testing.assert_allclose(us[2 * N :] - rs[2 * N :], uc - rc, atol=1e-9)
    np.testing.assert_allclose(vals, vals[0], atol=1e-6 * max(1.0, abs(vals[0])))
