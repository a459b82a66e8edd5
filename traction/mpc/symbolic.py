"""The MPC's condensed QP as CasADi Functions of the model parameters: what ``traction
codegen`` turns into C.

The same QP as :class:`traction.mpc.qp.CondensedQP` (a test checks the two agree), written with
CasADi so that the whole chain from the tissue parameters to the QP data is one symbolic
graph: the model's Jacobians (``TractionModel.jacobians``), the zero-order hold, the
prediction over the horizon, the Hessian and the constraint rows. Rows are grouped by kind
rather than interleaved by step (the order of rows does not change the solution):

    [u_j bounds (2N); moves (2N); F_g (N); F_p (N); F_s (N); d_p incremental (N);
     d_p total (N); slacks (7)]

The zero-order hold is exp([[A, B], [0, 0]] dt) by a Taylor series of order ``ZOH_ORDER``
after scaling by 2^-``ZOH_SQUARINGS`` and squaring back: below 1e-15 relative for
|A| dt up to about 100 (a test pins it to ``scipy.linalg.expm``).

Absent bounds are +-``BIG`` (the C solver treats anything beyond 1e19 as absent).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from traction.model.geometry import grasp_ratio_expr
from traction.model.statespace import TractionModel
from traction.mpc.qp import NS, SLACKS, move_matrix

BIG = 1e20
ZOH_ORDER = 12
ZOH_SQUARINGS = 10


def zoh(A: ca.MX, B: ca.MX, dt: float) -> tuple[ca.MX, ca.MX]:
    """(Ad, Bd) of the exact zero-order hold, by scaling, Taylor series and squaring."""
    n, m = A.shape[0], B.shape[1]
    M = ca.vertcat(ca.horzcat(A, B), ca.MX(m, n + m)) * (dt / 2.0**ZOH_SQUARINGS)
    E = ca.MX.eye(n + m)
    term = ca.MX.eye(n + m)
    for k in range(1, ZOH_ORDER + 1):
        term = ca.mtimes(term, M) / k
        E = E + term
    for _ in range(ZOH_SQUARINGS):
        E = ca.mtimes(E, E)
    return E[:n, :n], E[:n, n:]


@dataclasses.dataclass(frozen=True)
class QPConstants:
    """What is fixed when the code is generated (from :class:`MPCSettings`)."""

    N: int
    dt_pred_s: float
    R: tuple[float, float]
    W: tuple[float, float]
    rho1: float
    rho2: float
    Fg_max_N: float
    Fp_max_N: float
    Fs_min_N: float
    Fs_max_N: float
    dp_inc_max_mm: float
    dp_tot_max_mm: float


class SymbolicQP:
    """CasADi Functions ``output``, ``matrices`` and ``vectors`` for one model and constants.

    * ``output(p, x0, u_prev) -> y`` : the model's forces at the estimate.
    * ``matrices(p, x0, u_prev, Qw) -> (H, At, Phi, F, Edp, D)``: Hessian (nz x nz), the
      constraint rows transposed (nz x nrows), and the prediction data the vectors need.
    * ``vectors(p, x0, u_prev, y_hat, refs, u_bounds, du_bounds, dp_origins, Qw, Phi, F, Edp,
      D) -> (g, lo, hi, Y0)`` with refs, u_bounds, du_bounds flattened step-major (N x 2).
    """

    def __init__(self, model: TractionModel, c: QPConstants) -> None:
        self.model, self.c = model, c
        N, nx = c.N, model.nx
        npar = len(model.param_names)
        self.N, self.nx, self.np = N, nx, npar
        self.nu = 2 * N
        self.nz = self.nu + NS
        self.nrows = 4 * N + 5 * N + NS
        p = ca.MX.sym("p", npar)
        x0 = ca.MX.sym("x0", nx)
        u_prev = ca.MX.sym("u_prev", 2)
        Qw = ca.MX.sym("Qw", 2)
        y = model.outputs(x0, u_prev, p)[0]
        self.output = ca.Function("tm_output", [p, x0, u_prev], [y], ["p", "x0", "u_prev"], ["y"])

        Ac, Bc, C, D = model.jacobians(x0, u_prev, p)
        Ad, Bd = zoh(Ac, Bc, c.dt_pred_s)
        powers = [ca.MX.eye(nx)]
        for _ in range(N):
            powers.append(ca.mtimes(Ad, powers[-1]))
        PB = [ca.mtimes(powers[k], Bd) for k in range(N)]
        CPB = [ca.mtimes(C, PB[k]) for k in range(N)]
        rows = []
        dp_rows = []
        for j in range(1, N + 1):
            blocks, dblocks = [], []
            for i in range(N):
                if i < j:
                    b = CPB[j - 1 - i]
                    if i == j - 1:
                        b = b + D
                    blocks.append(b)
                    dblocks.append(PB[j - 1 - i][0, :])
                else:
                    blocks.append(ca.MX(2, 2))
                    dblocks.append(ca.MX(1, 2))
            rows.append(ca.horzcat(*blocks))
            dp_rows.append(ca.horzcat(*dblocks))
        Phi = ca.vertcat(*rows)  # (2N, 2N)
        Psidp = ca.vertcat(*dp_rows)  # (N, 2N)
        I = ca.MX.eye(nx)
        F = ca.vertcat(*[ca.mtimes(C, powers[j] - I) for j in range(1, N + 1)])  # (2N, nx)
        Edp = ca.vertcat(*[(powers[j] - I)[0, :] for j in range(1, N + 1)])  # (N, nx)
        M = ca.DM(move_matrix(N))
        Qb = ca.repmat(Qw, N, 1)
        Rb = ca.DM(np.tile(c.R, N))
        Wb = ca.DM(np.tile(c.W, N))
        Huu = (
            ca.mtimes(Phi.T, ca.mtimes(ca.diag(Qb), Phi))
            + ca.DM(M.T @ np.diag(np.tile(c.R, N)) @ M)
            + ca.diag(Wb)
        )
        H = ca.diagcat(2 * Huu, ca.DM.eye(NS) * (2 * c.rho2))
        G = grasp_ratio_expr(p[3], p[2], p[0], p[1])
        ig = list(range(0, 2 * N, 2))
        ip = list(range(1, 2 * N, 2))
        Phig, Phip = Phi[ig, :], Phi[ip, :]

        def slack_cols(pairs):
            S = np.zeros((N, NS))
            for name, sign in pairs:
                S[:, SLACKS.index(name)] = sign
            return ca.DM(S)

        A = ca.vertcat(
            ca.horzcat(ca.DM.eye(self.nu), ca.DM(self.nu, NS)),
            ca.horzcat(M, ca.DM(self.nu, NS)),
            ca.horzcat(Phig, slack_cols([("Fg_low", 1.0), ("Fg_high", -1.0)])),
            ca.horzcat(Phip, slack_cols([("Fp_high", -1.0)])),
            ca.horzcat(Phig / G - Phip, slack_cols([("Fs_low", 1.0), ("Fs_high", -1.0)])),
            ca.horzcat(Psidp, slack_cols([("dp_inc", -1.0)])),
            ca.horzcat(Psidp, slack_cols([("dp_tot", -1.0)])),
            ca.horzcat(ca.DM(NS, self.nu), ca.DM.eye(NS)),
        )
        self.matrices = ca.Function(
            "tm_matrices",
            [p, x0, u_prev, Qw],
            [
                ca.densify(H),
                ca.densify(A.T),
                ca.densify(Phi),
                ca.densify(F),
                ca.densify(Edp),
                ca.densify(D),
            ],
            ["p", "x0", "u_prev", "Qw"],
            ["H", "At", "Phi", "F", "Edp", "D"],
        )

        # ---- vectors, from the prediction data
        y_hat = ca.MX.sym("y_hat", 2)
        refs = ca.MX.sym("refs", 2 * N)
        ub = ca.MX.sym("u_bounds", 2 * N)
        dub = ca.MX.sym("du_bounds", 2 * N)
        dpo = ca.MX.sym("dp_origins", 2)
        Phi_in = ca.MX.sym("Phi", 2 * N, 2 * N)
        F_in = ca.MX.sym("F", 2 * N, nx)
        Edp_in = ca.MX.sym("Edp", N, nx)
        D_in = ca.MX.sym("D", 2, 2)
        Y0 = ca.repmat(y_hat - ca.mtimes(D_in, u_prev), N, 1) + ca.mtimes(F_in, x0)
        X0dp = x0[0] + ca.mtimes(Edp_in, x0)
        m0 = ca.vertcat(u_prev, ca.DM.zeros(2 * N - 2))
        qU = ca.mtimes(Phi_in.T, Qb * (Y0 - refs)) - ca.mtimes(ca.DM(M.T), Rb * m0)
        g = ca.vertcat(2 * qU, ca.DM.ones(NS) * c.rho1)
        yg, yp = Y0[ig], Y0[ip]
        fs0 = yg / G - yp
        ones = ca.DM.ones(N)
        lo = ca.vertcat(
            -ub,
            m0 - dub,
            -yg,
            -BIG * ones,
            c.Fs_min_N - fs0,
            -BIG * ones,
            -BIG * ones,
            ca.DM.zeros(NS),
        )
        hi = ca.vertcat(
            ub,
            m0 + dub,
            c.Fg_max_N - yg,
            c.Fp_max_N - yp,
            c.Fs_max_N - fs0,
            c.dp_inc_max_mm + dpo[0] - X0dp,
            c.dp_tot_max_mm + dpo[1] - X0dp,
            BIG * ca.DM.ones(NS),
        )
        self.vectors = ca.Function(
            "tm_vectors",
            [p, x0, u_prev, y_hat, refs, ub, dub, dpo, Qw, Phi_in, F_in, Edp_in, D_in],
            [g, lo, hi, Y0],
            [
                "p",
                "x0",
                "u_prev",
                "y_hat",
                "refs",
                "u_bounds",
                "du_bounds",
                "dp_origins",
                "Qw",
                "Phi",
                "F",
                "Edp",
                "D",
            ],
            ["g", "lo", "hi", "Y0"],
        )

    def functions(self) -> list[ca.Function]:
        return [self.output, self.matrices, self.vectors]

    def fingerprint(self) -> str:
        """The Functions' serialized graphs: changes whenever the model or the QP does."""
        return "\n".join(f.serialize() for f in self.functions())
