"""The MPC's quadratic program: built once, only its data updated in the loop.

Decision vector: the inputs u_j = [u1, u2] (mm/s) over the horizon, the states, and seven
slacks s >= 0. Prediction over the horizon (x_{j+1} = Ad x_j + Bd u_j; the forces respond to
the velocity of the step before, y_j = C x_j + D u_{j-1} + d), where y_hat, the current
estimate of the forces, stands for C x0 + d (so the disturbance d needs no separate state:
see :mod:`traction.mpc.controller`). The jaw displacement d_p,j is predicted likewise.

Cost: sum_j |Y_j - r_j|^2_Q + sum_j |u_j - u_{j-1}|^2_R + |u_j|^2_W + rho1 1's + rho2 |s|^2.
Hard: |u_j| <= u_max, |u_j - u_{j-1}| <= du_max (u_{-1} = the last command).
Soft (exact penalty): 0 <= F_g <= F_g_max, F_p <= F_p_max, F_s_min <= F_s <= F_s_max with
F_s = F_g / G - F_p, d_p - d_p,inc0 <= inc_max and d_p - d_p,tot0 <= tot_max.

:class:`SparseQP` is the product's form (OSQP's, states as variables); the condensed form
(inputs only) is test-only code, ``tests/mpc/condensed.py``, the second formulation it is
held to.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from traction.settings import renamed_fields

SLACKS = ("Fg_low", "Fg_high", "Fp_high", "Fs_low", "Fs_high", "dp_inc", "dp_tot")
NS = len(SLACKS)
OUT_ROWS = ("Fg", "Fp", "Fs", "dp_inc", "dp_tot")
INF = np.inf


@dataclasses.dataclass(frozen=True)
class Weights:
    Q: np.ndarray  # (2,) output weights per step [F_g, F_p], 1/N^2
    R: np.ndarray  # (2,) move weights per step, (s/mm)^2
    W: np.ndarray  # (2,) input weights per step, (s/mm)^2
    rho1: float  # exact-penalty (L1) weight on slacks
    rho2: float  # small quadratic weight on slacks (strict convexity)


@renamed_fields(
    {
        "Fg_max": "Fg_max_N",
        "Fp_max": "Fp_max_N",
        "Fs_min": "Fs_min_N",
        "Fs_max": "Fs_max_N",
        "dp_inc_max": "dp_inc_max_mm",
        "dp_tot_max": "dp_tot_max_mm",
    }
)  # until 0.x
@dataclasses.dataclass(frozen=True)
class Limits:
    u_max: np.ndarray  # (2,) mm/s
    du_max: np.ndarray  # (2,) mm/s per step
    Fg_max_N: float
    Fp_max_N: float
    Fs_min_N: float
    Fs_max_N: float
    dp_inc_max_mm: float
    dp_tot_max_mm: float


def move_matrix(N: int, m: int = 2) -> np.ndarray:
    """M with (M U)_j = u_j - u_{j-1} (u_{-1} enters through the constant m0)."""
    M = np.eye(m * N)
    M[m:, :-m] -= np.eye(m * (N - 1))
    return M


def _full_pattern_csc(dense: np.ndarray, mask: np.ndarray) -> sp.csc_matrix:
    """CSC of ``dense`` keeping every entry of ``mask`` (explicit zeros included), so the
    sparsity pattern never changes when values are updated."""
    col_idx, row_idx = np.nonzero(mask.T)  # column-major order, rows sorted within a column
    rows, cols = row_idx, col_idx
    data = dense[rows, cols]
    indptr = np.zeros(dense.shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    indptr = np.cumsum(indptr)
    return sp.csc_matrix((data, rows, indptr), shape=dense.shape)


class SparseQP:
    """The same QP with the states as variables (OSQP's natural, well-conditioned form).

    z = [u_0..u_{N-1} (2N), x_1..x_N (nN), s (7)]. Equalities x_{j+1} = Ad x_j + Bd u_j
    (x_0 given); outputs y_j = C x_j + D u_{j-1} + c with c = y_hat - C x0 - D u_prev, which
    is exactly the condensed prediction Y0 + Phi U. Row layout: [0, nN) dynamics, then 2N
    input bounds, 2N moves, five output rows per step, seven slack rows. The first state is
    the jaw displacement d_p.
    """

    def __init__(self, N: int, G: float, nx: int = 2) -> None:
        if N < 1:
            raise ValueError(f"horizon N = {N} must be >= 1")
        self.N, self.G, self.n = N, G, nx
        self.nu = 2 * N
        self.nx = nx * N
        self.nz = self.nu + self.nx + NS
        self.ndyn = nx * N
        self.nrows = self.ndyn + 4 * N + len(OUT_ROWS) * N + NS
        self.M = move_matrix(N)
        rng = np.random.default_rng(0)
        n = nx
        probe = (
            rng.random((n, n)) + 0.1,
            rng.random((n, 2)) + 0.1,
            rng.random((2, n)) + 0.1,
            rng.random((2, 2)) + 0.1,
        )
        P, A = self._dense(*probe, np.ones(2), np.ones(2), np.ones(2), 1.0)
        self.P_mask = np.triu((P != 0) | np.eye(self.nz, dtype=bool))
        self.A_mask = A != 0

    def _ix(self, j: int) -> slice:
        """Columns of x_j (j = 1..N)."""
        return slice(self.nu + self.n * (j - 1), self.nu + self.n * j)

    def _iu(self, j: int) -> slice:
        return slice(2 * j, 2 * j + 2)

    def _dense(self, Ad, Bd, C, D, Q, R, W, rho2):
        N, nu, nz = self.N, self.nu, self.nz
        Qm = np.diag(Q)
        P = np.zeros((nz, nz))
        Hu = self.M.T @ (np.tile(R, N)[:, None] * self.M) + np.diag(np.tile(W, N))
        P[:nu, :nu] += Hu
        for j in range(1, N + 1):
            ix, iu = self._ix(j), self._iu(j - 1)
            P[ix, ix] += C.T @ Qm @ C
            P[iu, iu] += D.T @ Qm @ D
            P[ix, iu] += C.T @ Qm @ D
            P[iu, ix] += D.T @ Qm @ C
        P *= 2
        P[nu + self.nx :, nu + self.nx :] = 2 * rho2 * np.eye(NS)
        A = np.zeros((self.nrows, nz))
        n, nd = self.n, self.ndyn
        for j in range(1, N + 1):
            r = slice(n * (j - 1), n * j)
            A[r, self._ix(j)] = np.eye(n)
            A[r, self._iu(j - 1)] = -Bd
            if j > 1:
                A[r, self._ix(j - 1)] = -Ad
        A[nd : nd + 2 * N, :nu] = np.eye(nu)
        A[nd + 2 * N : nd + 4 * N, :nu] = self.M
        s0 = nu + self.nx
        s = {name: s0 + k for k, name in enumerate(SLACKS)}
        Cs = C[0] / self.G - C[1]
        Ds = D[0] / self.G - D[1]
        for j in range(1, N + 1):
            r = nd + 4 * N + len(OUT_ROWS) * (j - 1)
            ix, iu = self._ix(j), self._iu(j - 1)
            A[r, ix], A[r, iu] = C[0], D[0]
            A[r, s["Fg_low"]], A[r, s["Fg_high"]] = 1.0, -1.0
            A[r + 1, ix], A[r + 1, iu], A[r + 1, s["Fp_high"]] = C[1], D[1], -1.0
            A[r + 2, ix], A[r + 2, iu] = Cs, Ds
            A[r + 2, s["Fs_low"]], A[r + 2, s["Fs_high"]] = 1.0, -1.0
            A[r + 3, ix.start], A[r + 3, s["dp_inc"]] = 1.0, -1.0
            A[r + 4, ix.start], A[r + 4, s["dp_tot"]] = 1.0, -1.0
        A[-NS:, s0:] = np.eye(NS)
        return P, A

    def matrices(self, model, weights: Weights) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """``model`` = (Ad, Bd, C, D)."""
        P, A = self._dense(*model, weights.Q, weights.R, weights.W, weights.rho2)
        return _full_pattern_csc(P, self.P_mask), _full_pattern_csc(A, self.A_mask)

    def vectors(
        self,
        model,
        weights: Weights,
        limits: Limits,
        y_hat,
        x0,
        u_prev,
        refs,
        u_bounds,
        dp_origins,
        du_bounds=None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Ad, Bd, C, D = model
        N, nu = self.N, self.nu
        c = y_hat - C @ x0 - D @ u_prev
        Qm = np.diag(weights.Q)
        q = np.zeros(self.nz)
        m0 = np.zeros(nu)
        m0[:2] = u_prev
        q[:nu] = -2 * self.M.T @ (np.tile(weights.R, N) * m0)
        for j in range(1, N + 1):
            e = c - refs[j - 1]
            q[self._ix(j)] += 2 * C.T @ Qm @ e
            q[self._iu(j - 1)] += 2 * D.T @ Qm @ e
        q[nu + self.nx :] = weights.rho1
        lo = np.empty(self.nrows)
        hi = np.empty(self.nrows)
        n, nd = self.n, self.ndyn
        lo[:n], hi[:n] = Ad @ x0, Ad @ x0
        lo[n:nd], hi[n:nd] = 0.0, 0.0
        ub = u_bounds.ravel()
        lo[nd : nd + 2 * N], hi[nd : nd + 2 * N] = -ub, ub
        du = np.tile(limits.du_max, N) if du_bounds is None else np.ravel(du_bounds)
        lo[nd + 2 * N : nd + 4 * N], hi[nd + 2 * N : nd + 4 * N] = m0 - du, m0 + du
        cs = c[0] / self.G - c[1]
        k = len(OUT_ROWS)
        r0 = nd + 4 * N
        lo[r0::k][:N], hi[r0::k][:N] = -c[0], limits.Fg_max_N - c[0]
        lo[r0 + 1 :: k][:N], hi[r0 + 1 :: k][:N] = -INF, limits.Fp_max_N - c[1]
        lo[r0 + 2 :: k][:N], hi[r0 + 2 :: k][:N] = limits.Fs_min_N - cs, limits.Fs_max_N - cs
        lo[r0 + 3 :: k][:N], hi[r0 + 3 :: k][:N] = -INF, limits.dp_inc_max_mm + dp_origins[0]
        lo[r0 + 4 :: k][:N], hi[r0 + 4 :: k][:N] = -INF, limits.dp_tot_max_mm + dp_origins[1]
        lo[-NS:], hi[-NS:] = 0.0, INF
        return q, lo, hi


def solve_interior_point(P, q, A, lo, hi, tol: float = 1e-9):
    """min 1/2 z'Pz + q'z subject to lo <= Az <= hi by Clarabel (an interior-point method:
    another family than OSQP's ADMM), as Az + s = b with s in a zero cone (equalities) and
    a nonnegative cone (each finite side). Returns (z, status): z None unless solved."""
    import clarabel

    P = sp.triu(sp.csc_matrix(P)).tocsc()
    A = sp.csr_matrix(A)
    eq = np.isfinite(lo) & np.isfinite(hi) & (lo == hi)
    up = np.isfinite(hi) & ~eq
    dn = np.isfinite(lo) & ~eq
    M = sp.vstack([A[eq], A[up], -A[dn]]).tocsc()
    b = np.concatenate([hi[eq], hi[up], -lo[dn]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + dn.sum()))]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = tol
    sol = clarabel.DefaultSolver(P, np.asarray(q, dtype=float), M, b, cones, s).solve()
    status = str(sol.status)
    return (np.asarray(sol.x, dtype=float) if status == "Solved" else None), status
