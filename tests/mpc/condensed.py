"""The MPC's QP in its condensed form: test-only code (issue 28), the second formulation the
product's sparse QP (:class:`traction.mpc.qp.SparseQP`, states as variables) and the symbolic
one (:mod:`traction.mpc.symbolic`) are held to. Its inputs alone are the decision variables:

    Y = Y0 + Phi U,   Y0_j = y_hat - D u_prev + C (Ad^j - I) x0,
    Phi_{j,i} = C Ad^{j-1-i} Bd (i < j)  +  D (i = j - 1)

Row layout: [0, 2N) input bounds, [2N, 4N) moves, then five output rows per step (F_g, F_p,
F_s, d_p incremental, d_p total), then the seven slack rows. Used by ``tests/mpc`` and
``benchmarks/solvers.py``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp  # noqa: F401  (the masks' sparse form)

from traction.mpc.qp import (  # noqa: F401
    INF,
    NS,
    OUT_ROWS,
    SLACKS,
    Limits,
    Weights,
    _full_pattern_csc,
    move_matrix,
)


def prediction(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, D: np.ndarray, N: int):
    """(Phi, Psi, F, E): outputs Y = Y0 + Phi U with free-response factors F_j = C(Ad^j - I),
    states X - x0 = E x0 + Psi U with E_j = Ad^j - I. Shapes (2N, 2N), (2N, 2N), (2N, 2),
    (2N, 2)."""
    n, m = Bd.shape
    ny = C.shape[0]
    Phi = np.zeros((ny * N, m * N))
    Psi = np.zeros((n * N, m * N))
    F = np.zeros((ny * N, n))
    E = np.zeros((n * N, n))
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(Ad @ powers[-1])
    for j in range(1, N + 1):
        E[(j - 1) * n : j * n] = powers[j] - np.eye(n)
        F[(j - 1) * ny : j * ny] = C @ (powers[j] - np.eye(n))
        for i in range(j):
            blk = powers[j - 1 - i] @ Bd
            Psi[(j - 1) * n : j * n, i * m : (i + 1) * m] = blk
            Phi[(j - 1) * ny : j * ny, i * m : (i + 1) * m] = C @ blk
        Phi[(j - 1) * ny : j * ny, (j - 1) * m : j * m] += D
    return Phi, Psi, F, E


class CondensedQP:
    """Matrices and vectors of the MPC's QP for horizon N (see the module docstring)."""

    def __init__(self, N: int, G: float, nx: int = 2) -> None:
        if N < 1:
            raise ValueError(f"horizon N = {N} must be >= 1")
        self.N, self.G, self.n = N, G, nx
        self.nu = 2 * N
        self.nz = self.nu + NS
        self.nrows = 4 * N + len(OUT_ROWS) * N + NS
        self.M = move_matrix(N)
        # structural patterns: any model gives nonzeros only here
        rng = np.random.default_rng(0)
        n = nx
        probe = prediction(
            np.eye(n) + rng.random((n, n)),
            rng.random((n, 2)) + 0.1,
            rng.random((2, n)) + 0.1,
            rng.random((2, 2)) + 0.1,
            N,
        )
        _, A_dense = self._dense(probe, np.ones(2), np.ones(2), np.ones(2), 1.0)
        self.P_mask = np.zeros((self.nz, self.nz), dtype=bool)
        self.P_mask[: self.nu, : self.nu] = np.triu(np.ones((self.nu, self.nu), dtype=bool))
        self.P_mask[np.arange(self.nu, self.nz), np.arange(self.nu, self.nz)] = True
        self.A_mask = (A_dense != 0) | self._slack_mask()

    def _slack_mask(self) -> np.ndarray:
        mask = np.zeros((self.nrows, self.nz), dtype=bool)
        mask[-NS:, self.nu :] = np.eye(NS, dtype=bool)
        return mask

    def _dense(self, pred, Q, R, W, rho2):
        Phi, Psi, _, _ = pred
        N, nu, nz = self.N, self.nu, self.nz
        Qb = np.tile(Q, N)
        Rb = np.tile(R, N)
        Wb = np.tile(W, N)
        H = Phi.T @ (Qb[:, None] * Phi) + self.M.T @ (Rb[:, None] * self.M) + np.diag(Wb)
        P = np.zeros((nz, nz))
        P[:nu, :nu] = 2 * H
        P[nu:, nu:] = 2 * rho2 * np.eye(NS)
        A = np.zeros((self.nrows, nz))
        A[:nu, :nu] = np.eye(nu)
        A[nu : 2 * nu, :nu] = self.M
        s = {name: nu + k for k, name in enumerate(SLACKS)}
        for j in range(N):
            r = 2 * nu + len(OUT_ROWS) * j
            g, p = Phi[2 * j], Phi[2 * j + 1]
            dp = Psi[self.n * j]  # first state: jaw displacement d_p
            A[r, :nu], A[r, s["Fg_low"]], A[r, s["Fg_high"]] = g, 1.0, -1.0
            A[r + 1, :nu], A[r + 1, s["Fp_high"]] = p, -1.0
            A[r + 2, :nu] = g / self.G - p
            A[r + 2, s["Fs_low"]], A[r + 2, s["Fs_high"]] = 1.0, -1.0
            A[r + 3, :nu], A[r + 3, s["dp_inc"]] = dp, -1.0
            A[r + 4, :nu], A[r + 4, s["dp_tot"]] = dp, -1.0
        A[-NS:, nu:] = np.eye(NS)
        return P, A

    def matrices(self, pred, weights: Weights) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """P (upper triangle) and A as CSC with the fixed patterns."""
        P, A = self._dense(pred, weights.Q, weights.R, weights.W, weights.rho2)
        return _full_pattern_csc(P, self.P_mask), _full_pattern_csc(A, self.A_mask)

    def vectors(
        self,
        pred,
        weights: Weights,
        limits: Limits,
        y_hat: np.ndarray,
        x0: np.ndarray,
        u_prev: np.ndarray,
        refs: np.ndarray,
        D: np.ndarray,
        u_bounds: np.ndarray,
        dp_origins: tuple[float, float],
        du_bounds: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, l, u, Y0) for the current estimate, reference preview ``refs`` (N, 2),
        per-step input bounds ``u_bounds`` (N, 2) (|u_j,i| <= u_bounds[j, i]) and move bounds
        ``du_bounds`` (N, 2) (default: ``limits.du_max`` at every step)."""
        Phi, Psi, F, E = pred
        N, nu = self.N, self.nu
        Y0 = np.tile(y_hat - D @ u_prev, N) + F @ x0
        X0 = np.tile(x0, N) + E @ x0
        Qb, Rb = np.tile(weights.Q, N), np.tile(weights.R, N)
        m0 = np.zeros(nu)
        m0[:2] = u_prev
        qU = Phi.T @ (Qb * (Y0 - refs.ravel())) - self.M.T @ (Rb * m0)
        q = np.concatenate([2 * qU, np.full(NS, weights.rho1)])
        lo = np.empty(self.nrows)
        hi = np.empty(self.nrows)
        ub = u_bounds.ravel()
        lo[:nu], hi[:nu] = -ub, ub
        du = np.tile(limits.du_max, N) if du_bounds is None else np.ravel(du_bounds)
        lo[nu : 2 * nu], hi[nu : 2 * nu] = m0 - du, m0 + du
        for j in range(N):
            r = 2 * nu + len(OUT_ROWS) * j
            yg, yp = Y0[2 * j], Y0[2 * j + 1]
            dp0 = X0[self.n * j]
            fs0 = yg / self.G - yp
            lo[r], hi[r] = -yg, limits.Fg_max_N - yg
            lo[r + 1], hi[r + 1] = -INF, limits.Fp_max_N - yp
            lo[r + 2], hi[r + 2] = limits.Fs_min_N - fs0, limits.Fs_max_N - fs0
            lo[r + 3], hi[r + 3] = -INF, limits.dp_inc_max_mm + dp_origins[0] - dp0
            lo[r + 4], hi[r + 4] = -INF, limits.dp_tot_max_mm + dp_origins[1] - dp0
        lo[-NS:], hi[-NS:] = 0.0, INF
        return q, lo, hi, Y0
