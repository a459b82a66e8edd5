/* The whole MPC step as one C call: disturbance filter, QP data, QP solve, first move.
 * Generated configuration in traction_mpc_config.h, the QP data (CasADi) in tm_data.c.
 * See traction/mpc/codegen.py for the input and output layouts.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
#include <string.h>
#include <math.h>
#include <time.h>

#include "traction_mpc_config.h"
#include "tm_data.h"
#include "qp_dual.c"

#if defined(_WIN32)
#define TM_EXPORT __declspec(dllexport)
#else
#define TM_EXPORT __attribute__((visibility("default")))
#endif

#define NU (2 * TM_N)

/* inputs */
#define IN_P 0
#define IN_X0 (IN_P + TM_NP)
#define IN_UPREV (IN_X0 + TM_NX)
#define IN_YMEAS (IN_UPREV + 2)
#define IN_DPREV (IN_YMEAS + 2)
#define IN_FIRST (IN_DPREV + 2)
#define IN_L (IN_FIRST + 1)
#define IN_REFS (IN_L + 1)
#define IN_UB (IN_REFS + NU)
#define IN_DUB (IN_UB + NU)
#define IN_DPO (IN_DUB + NU)
#define IN_QW (IN_DPO + 2)
#define N_IN (IN_QW + 2)
/* outputs */
#define OUT_U 0
#define OUT_STATUS 2
#define OUT_ITER 3
#define OUT_D 4
#define OUT_YHAT 6
#define OUT_YPRED 8
#define OUT_Z (OUT_YPRED + NU)
#define N_OUT (OUT_Z + TM_NZ)

static double H[TM_NZ * TM_NZ], At[TM_NZ * TM_NROWS], Phi[NU * NU], F[NU * TM_NX],
    Edp[TM_N * TM_NX], Dm[4], J0[TM_NZ * TM_NZ], Lw[TM_NZ * TM_NZ];
static double g[TM_NZ], lo[TM_NROWS], hi[TM_NROWS], Y0[NU], lam[TM_NROWS], rnorm[TM_NROWS];
static double qpw[2 * TM_NZ * TM_NZ + 6 * TM_NZ];
static int qpiw[TM_NZ], actw[TM_NZ], qw = 0;
static double Jw[TM_NZ * TM_NZ], Rw[TM_NZ * TM_NZ];
static double key[TM_NP + 2];
static int have_matrices = 0, factor_status = 0;

static casadi_real cw[TM_SZ_W];
static casadi_int ciw[TM_SZ_IW];
static const casadi_real *carg[TM_SZ_ARG];
static casadi_real *cres[TM_SZ_RES];

TM_EXPORT const char *traction_mpc_hash(void) { return TM_HASH; }

TM_EXPORT int traction_mpc_sizes(int *out) {
    out[0] = N_IN;
    out[1] = N_OUT;
    out[2] = TM_N;
    out[3] = TM_NX;
    out[4] = TM_NP;
    out[5] = TM_NZ;
    out[6] = TM_NROWS;
    return 7;
}

TM_EXPORT void traction_mpc_reset(void) { have_matrices = 0; }

TM_EXPORT int traction_mpc_step(const double *in, double *out) {
    const double *p = in + IN_P, *x0 = in + IN_X0, *u_prev = in + IN_UPREV;
    double y_mod[2], y_hat[2], d[2];
    int i, iter = 0, status;
    for (i = 0; i < N_IN; ++i)
        if (!isfinite(in[i])) {
            out[OUT_STATUS] = QPD_NAN;
            out[OUT_ITER] = 0;
            return QPD_NAN;
        }
    carg[0] = p; /* the three Functions' first arguments, the same for all */
    carg[1] = x0;
    carg[2] = u_prev;
    cres[0] = y_mod;
    if (tm_output(carg, cres, ciw, cw, 0)) return -1;
    for (i = 0; i < 2; ++i) {
        double dm = in[IN_YMEAS + i] - y_mod[i];
        d[i] = in[IN_FIRST] != 0.0 ? dm : in[IN_DPREV + i] + in[IN_L] * (dm - in[IN_DPREV + i]);
        y_hat[i] = y_mod[i] + d[i];
        out[OUT_D + i] = d[i];
        out[OUT_YHAT + i] = y_hat[i];
    }
    if (!have_matrices || !TM_LINEAR || memcmp(key, p, sizeof(double) * TM_NP) != 0 ||
        memcmp(key + TM_NP, in + IN_QW, sizeof(double) * 2) != 0) {
        carg[3] = in + IN_QW;
        cres[0] = H;
        cres[1] = At;
        cres[2] = Phi;
        cres[3] = F;
        cres[4] = Edp;
        cres[5] = Dm;
        if (tm_matrices(carg, cres, ciw, cw, 0)) return -1;
        factor_status = qpd_factor(TM_NZ, H, J0, Lw);
        qpd_row_norms(TM_NZ, TM_NROWS, At, rnorm);
        /* prepared start: the slacks' bounds s >= 0 (the last TM_NS rows' lower sides) are
         * active at the optimum whenever no soft limit is reached */
        memcpy(Jw, J0, sizeof(J0));
        qw = 0;
        if (factor_status == QPD_SOLVED)
            for (i = 0; i < TM_NS; ++i)
                qpd_add(TM_NZ, Jw, Rw, actw, &qw, At, 2 * (TM_NROWS - TM_NS + i), qpw);
        memcpy(key, p, sizeof(double) * TM_NP);
        memcpy(key + TM_NP, in + IN_QW, sizeof(double) * 2);
        have_matrices = 1;
    }
    if (factor_status != QPD_SOLVED) {
        out[OUT_STATUS] = factor_status;
        out[OUT_ITER] = 0;
        return factor_status;
    }
    carg[3] = y_hat;
    carg[4] = in + IN_REFS;
    carg[5] = in + IN_UB;
    carg[6] = in + IN_DUB;
    carg[7] = in + IN_DPO;
    carg[8] = in + IN_QW;
    carg[9] = Phi;
    carg[10] = F;
    carg[11] = Edp;
    carg[12] = Dm;
    cres[0] = g;
    cres[1] = lo;
    cres[2] = hi;
    cres[3] = Y0;
    if (tm_vectors(carg, cres, ciw, cw, 0)) return -1;
    status = qpd_solve(TM_NZ, TM_NROWS, J0, Jw, Rw, actw, qw, g, At, rnorm, lo, hi, TM_TOL, TM_MAX_ITER, out + OUT_Z, lam,
                       &iter, qpw, qpiw);
    out[OUT_STATUS] = status;
    out[OUT_ITER] = iter;
    out[OUT_U] = out[OUT_Z];
    out[OUT_U + 1] = out[OUT_Z + 1];
    /* predicted forces Y = Y0 + Phi U */
    for (i = 0; i < NU; ++i) {
        double s = Y0[i];
        int k;
        for (k = 0; k < NU; ++k) s += Phi[i + k * NU] * out[OUT_Z + k];
        out[OUT_YPRED + i] = s;
    }
    return status;
}

/* ------------------------------------------------------------------------------------
 * The cycle around the step (the MPC's Python solve path in traction/mpc/controller.py is the reference, kept and
 * tested against this): the reference's preview on the prediction grid by numpy.interp's
 * rule for knots (PiecewiseLinear), the grasp mode's held F_p, the governor (targets beyond
 * the force limits tracked at the limit), the step, and the first move checked against the
 * hard limits. ``cyc`` (doubles, Python's buffer): see CY_* below; the knots from CY_KNOTS
 * (times, then F_g*, then F_p*). Returns the step's status, or -2 (nothing run: a time that
 * is not a number, which the Python path answers).
 * ------------------------------------------------------------------------------------ */
#define CY_T 0
#define CY_GRASP 1
#define CY_FPHOLD 2
#define CY_FG_MAX_N 3
#define CY_FP_MAX_N 4
#define CY_NKNOTS 5
#define CY_DT 6
#define CY_TOL 7
#define CY_U 8       /* out: the first move, on the limits where within tolerance */
#define CY_ACCEPT 10 /* out: 0 taken, 1 not finite, 2 outside the limits, -1 not checked */
#define CY_BEYOND 11 /* out: a target of the preview was beyond the limits */
#define CY_STEP_S 12 /* out: the step's own time (s), for the benchmarks */
#define CY_STATE 16  /* x0, u_prev, y_meas, d_prev, first: copied to the step's input */
#define CY_KNOTS 32

static double pymax(double a, double b) { return b > a ? b : a; }
static double pymin(double a, double b) { return b < a ? b : a; }

/* numpy.interp for one point, its operations in its order (traction.reference._interp) */
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((optimize("fp-contract=off")))
#endif
static double interp(double x, int n, const double *xp, const double *fp) {
#pragma STDC FP_CONTRACT OFF
    if (x >= xp[n - 1]) return fp[n - 1];
    if (x < xp[0]) return fp[0];
    int lo = 0, hi = n - 1; /* the last j with xp[j] <= x */
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if (xp[mid] <= x) lo = mid;
        else hi = mid;
    }
    int j = lo;
    if (xp[j] == x) return fp[j];
    double slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    double y = slope * (x - xp[j]) + fp[j];
    if (isnan(y)) {
        y = slope * (x - xp[j + 1]) + fp[j + 1];
        if (isnan(y) && fp[j] == fp[j + 1]) y = fp[j];
    }
    return y;
}

static double seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

TM_EXPORT int traction_mpc_cycle(double *in, double *out, double *cyc) {
    double t = cyc[CY_T];
    int n = (int)cyc[CY_NKNOTS], i, beyond = 0;
    if (!isfinite(t) || n < 1) return -2;
    const double *xp = cyc + CY_KNOTS, *fg = xp + n, *fp = fg + n;
    double *refs = in + IN_REFS;
    for (i = 0; i < TM_N; ++i) {
        double x = t + cyc[CY_DT] * (double)(i + 1), r[2], lo[2], hi[2];
        r[0] = interp(x, n, xp, fg);
        r[1] = cyc[CY_GRASP] != 0.0 ? cyc[CY_FPHOLD] : interp(x, n, xp, fp);
        lo[0] = 0.0, hi[0] = cyc[CY_FG_MAX_N], lo[1] = -INFINITY, hi[1] = cyc[CY_FP_MAX_N];
        for (int k = 0; k < 2; ++k) { /* numpy.clip: min(max(x, lo), hi) */
            double g = r[k] < lo[k] ? lo[k] : r[k];
            g = g > hi[k] ? hi[k] : g;
            if (!(g == r[k])) beyond = 1;
            refs[2 * i + k] = g;
        }
    }
    cyc[CY_BEYOND] = beyond;
    memcpy(in + IN_X0, cyc + CY_STATE, sizeof(double) * (TM_NX + 7));
    double t0 = seconds();
    int rc = traction_mpc_step(in, out);
    cyc[CY_STEP_S] = seconds() - t0;
    cyc[CY_ACCEPT] = -1;
    if (rc != 0) return rc;
    for (i = 0; i < TM_NZ; ++i)
        if (!isfinite(out[OUT_Z + i])) {
            cyc[CY_ACCEPT] = 1;
            return rc;
        }
    for (i = 0; i < 2; ++i) {
        double ui = out[OUT_Z + i], up = in[IN_UPREV + i], b = in[IN_UB + i], d = in[IN_DUB + i];
        double lo = pymax(-b, up - d), hi = pymin(b, up + d), tol = cyc[CY_TOL];
        if (ui < lo - tol || ui > hi + tol) {
            cyc[CY_ACCEPT] = 2;
            return rc;
        }
        cyc[CY_U + i] = pymin(pymax(ui, lo), hi);
    }
    cyc[CY_ACCEPT] = 0;
    return rc;
}
