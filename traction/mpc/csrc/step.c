/* The whole MPC step as one C call: disturbance filter, QP data, QP solve, first move.
 * Generated configuration in traction_mpc_config.h, the QP data (CasADi) in tm_data.c.
 * See traction/mpc/codegen.py for the input and output layouts.
 */
#include <string.h>
#include <math.h>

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
