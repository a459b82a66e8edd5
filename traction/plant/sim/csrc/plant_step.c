/* The simulated plant's internal steps in C: the twin of traction/plant/sim/simulated.py's mechanics.
 *
 * One call advances n internal steps of one control period: the drivers (lag, acceleration
 * and travel limits, backlash), the head's force balance (spring with its hysteresis, cable
 * and jaws, tissue with relaxation, the sheath's friction), each solved by the same
 * safeguarded Newton as the Python reference, in the same order of operations. The tissue
 * law is CasADi's generated C of traction.model.tissue (one definition for the controller's
 * model, the Python plant and this step).
 *
 * It never raises an event: at the first step where the Python plant would (a driver
 * reaching a travel limit, the grasp breaking, splitting or slipping) or where a Newton solve
 * does not converge, it returns without having changed the caller's state, and the caller runs
 * the period with the Python reference instead. Python owns the events, the sensors and the
 * random numbers; this file owns only the arithmetic.
 *
 * Layouts: see P_* and S_* below, mirrored by traction/plant/sim/compiled.py.
 */
#include <math.h>
#include <string.h>
#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

typedef double casadi_real;
typedef long long int casadi_int;
int tissue_kelvin_voigt(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                        casadi_real *w, int mem);
int tissue_strain_stiffening(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                             casadi_real *w, int mem);

enum {
    P_H, P_LAG,
    P_L_TAU, P_L_AMAX, P_L_TMIN, P_L_TMAX, P_L_BACKLASH,
    P_U_TAU, P_U_AMAX, P_U_TMIN, P_U_TMAX, P_U_BACKLASH,
    P_SHEATH, P_K1, P_E, P_FC,
    P_HYST, P_KS, P_N, P_C, P_HH, P_KH,
    P_SERIES, P_KC, P_JAW, P_GAP, P_KR,
    P_LAW, P_TP0, P_TP1, P_TP2,
    P_AM, P_BM,
    P_G, P_GAUGE_A,
    P_BREAK, P_SPLIT, P_SLIP_F0, P_SLIP_MU, P_INTACT, P_ATTACHED,
    P_U1, P_U2,
    /* the resection's bridge (traction/plant/sim/bridge.py), P_BRIDGE = 0 for the plain plant */
    P_BRIDGE, P_HELD, P_CUT_OFF, P_CUTTING, P_CUT_T0, P_CUT_W0, P_CUT_DEPTH, P_CUT_SIGN,
    P_CUT_T, P_SCISSORS, P_COLLAPSE_W, P_HOLD_FG, P_GAP_MM, P_EPS, P_SF, P_STRENGTH,
    P_STRENGTH_EXP, P_SPLIT_BASE, P_RELAX_A, P_RELAX_B, P_K0,
    P_COUNT
};
enum {
    S_L_POS, S_L_VEL, S_L_LIM, S_L_OUT,
    S_U_POS, S_U_VEL, S_U_LIM, S_U_OUT,
    S_X, S_FPROX, S_HSPRING, S_FDFILT, S_TS, S_P, S_FM, S_FD, S_FP, S_FS, S_FG, S_CONTACT,
    S_W, /* the bridge's remaining cross-section */
    S_COUNT
};
enum { OK = 0, EVENT = 1, NO_CONVERGENCE = 2 };

int traction_plant_sizes(int *np, int *ns) {
    *np = P_COUNT;
    *ns = S_COUNT;
    return 0;
}

typedef struct {
    const double *P;
    double *S;  /* the committed state (start of the step) */
    double dl, du;
    double tp[3];
    int iters_max;
    int sigma;        /* the sheath's slide direction, during its solve */
    double sheath_du; /* the upper driver's output, during the sheath's solve */
    int sheath_ok;    /* 0 once an inner solve failed during the sheath's solve */
    double am, bm;    /* the relaxation branch's coefficients this step */
    double push;      /* the scissors' push on F_p this step (bridge) */
    double split;     /* the split limit this step */
} Ctx;

/* ------------------------------------------------------------------ pieces of the head */
static void law(const Ctx *c, double d, double v, double out[3]) {
    const double *arg[3] = {&d, &v, c->tp};
    double *res[3] = {&out[0], &out[1], &out[2]};
    double w[8];
    if (c->P[P_LAW] == 1.0)
        tissue_strain_stiffening(arg, res, 0, w, 0);
    else
        tissue_kelvin_voigt(arg, res, 0, w, 0);
}

/* the held tissue's force (F, dF/dp, dF/dv): the law, or the bridge's (bridge.py's
 * _tissue_force: nothing once cut off; a smoothed one-sided contact until held; then the
 * law at the bridge's stretch, scaled by what is left of it, plus the scissors' push) */
static void tissue(const Ctx *c, double p, double v, double out[3]) {
    const double *P = c->P;
    if (P[P_BRIDGE] == 0.0) {
        law(c, p, v, out);
        return;
    }
    if (P[P_CUT_OFF] != 0.0) {
        out[0] = out[1] = out[2] = 0.0;
        return;
    }
    double q = p + P[P_GAP_MM];
    if (P[P_HELD] == 0.0) {
        double k = c->tp[0] * P[P_SF], eps = P[P_EPS];
        double z = -q / eps;
        if (z > 0) {
            double e = exp(-z);
            out[0] = -k * eps * (z + log1p(e));
            out[1] = k / (1.0 + e);
        } else {
            double e = exp(z);
            out[0] = -k * eps * log1p(e);
            out[1] = k * e / (1.0 + e);
        }
        out[2] = 0.0;
        return;
    }
    double f[3];
    law(c, q, v, f);
    double k = c->S[S_W] * P[P_SF];
    out[0] = k * f[0] + c->push;
    out[1] = k * f[1];
    out[2] = k * f[2];
}

/* (F, dF): k_s t, or with hysteresis the fitted nonlinearity plus the stop element */
static void spring(const Ctx *c, double t, double *F, double *dF) {
    const double *P = c->P;
    double ks = P[P_KS];
    if (P[P_HYST] == 0.0) {
        *F = ks * t;
        *dF = ks;
        return;
    }
    double n = P[P_N], cc = P[P_C];
    double f = ks * (t + n * (t * fabs(t) - cc * t));
    double df = fmax(ks * (1.0 + n * (2.0 * fabs(t) - cc)), 0.1 * ks);
    double H = P[P_HH], kh = P[P_KH];
    double hs = c->S[S_HSPRING] + kh * (t - c->S[S_TS]);
    if (hs > H) {
        *F = f + H;
        *dF = df;
    } else if (hs < -H) {
        *F = f - H;
        *dF = df;
    } else {
        *F = f + hs;
        *dF = df + kh;
    }
}

/* R(t): resisting force, slope, tissue force, relaxation force */
static void resist(const Ctx *c, double t, double R[4]) {
    const double *P = c->P;
    double Fs, dFs;
    spring(c, t, &Fs, &dFs);
    if (P[P_ATTACHED] != 0.0) {
        double h = P[P_H], p_old = c->S[S_P];
        double p = c->dl + t;
        double f[3];
        tissue(c, p, (p - p_old) / h, f);
        double Fm = c->am * c->S[S_FM] + c->bm * (p - p_old);
        R[0] = Fs + f[0] + Fm;
        R[1] = dFs + f[1] + f[2] / h + c->bm;
        R[2] = f[0];
        R[3] = Fm;
    } else {
        R[0] = Fs;
        R[1] = dFs;
        R[2] = 0.0;
        R[3] = 0.0;
    }
}

static void phi(const Ctx *c, double q, double *F, double *dF) {
    const double *P = c->P;
    double kc = P[P_KC], gap = P[P_GAP], kr = P[P_KR];
    if (P[P_JAW] == 0.0) {
        *F = kc * q;
        *dF = kc;
    } else if (q < gap) {
        *F = kr * q;
        *dF = kr;
    } else {
        *F = kr * gap + kc * (q - gap);
        *dF = kc;
    }
}

/* ------------------------------------------------------------------ the safeguarded Newton */
typedef void (*Fn)(Ctx *c, double x, double *val, double *slope);

/* root of an increasing g from x0 (simulated._root_increasing); 0 if it did not converge */
static int root_increasing(Fn g, Ctx *c, double x0, double tol, double *root, int *iters) {
    double lo = -INFINITY, hi = INFINITY, x = x0;
    for (int it = 1; it <= 100; it++) {
        double val, slope;
        g(c, x, &val, &slope);
        if (fabs(val) < tol) {
            *root = x;
            *iters = it;
            return 1;
        }
        if (val > 0)
            hi = x;
        else
            lo = x;
        double xn = x - val / slope;
        if (!(lo < xn && xn < hi))
            xn = (isfinite(lo) && isfinite(hi)) ? 0.5 * (lo + hi) : xn;
        if (fabs(xn - x) < 1e-14 * (1.0 + fabs(x))) {
            *root = xn;
            *iters = it;
            return 1;
        }
        x = xn;
    }
    return 0;
}

/* the spring balance: R(t) - Phi(d_u - t), or against the jaws' return spring alone */
static void g_series(Ctx *c, double x, double *val, double *slope) {
    double R[4], F, dF;
    resist(c, x, R);
    phi(c, c->du - x, &F, &dF);
    *val = R[0] - F;
    *slope = R[1] + dF;
}

static void g_return(Ctx *c, double x, double *val, double *slope) {
    double R[4], kr = c->P[P_KR];
    resist(c, x, R);
    *val = R[0] - kr * (c->du - x);
    *slope = R[1] + kr;
}

static int newton(Fn g, Ctx *c, double *t, double R[4]) {
    int it;
    if (!root_increasing(g, c, c->S[S_TS], 1e-13, t, &it))
        return 0;
    if (it > c->iters_max)
        c->iters_max = it;
    resist(c, *t, R);
    return 1;
}

/* the head's balance for a cable end at du: t_s, R, contact, K (SimulatedPlant._head) */
static int head(Ctx *c, double du, double *t, double R[4], int *contact, double *K) {
    const double *P = c->P;
    double gap = P[P_GAP], kr = P[P_KR];
    c->du = du;
    if (P[P_SERIES] == 0.0) {
        *t = du - gap;
        resist(c, *t, R);
        if (P[P_JAW] == 0.0 || R[0] >= kr * gap) {
            *contact = 1;
            *K = R[1];
        } else {
            *contact = 0;
            if (!newton(g_return, c, t, R))
                return 0;
            *K = kr * R[1] / (kr + R[1]);
        }
    } else {
        if (!newton(g_series, c, t, R))
            return 0;
        *contact = (P[P_JAW] == 0.0) || (du - *t) >= gap;
        double F, kp;
        phi(c, du - *t, &F, &kp);
        *K = kp * R[1] / (kp + R[1]);
    }
    return 1;
}

/* the capstan bound on |F_j| when sliding in direction sg, and its slope */
static void bound(const double *P, double F, int sg, double *Fb, double *dFb) {
    double e = P[P_E];
    double cc = sg > 0 ? (e - 1.0) : (1.0 - 1.0 / e);
    double sgn = F >= 0 ? 1.0 : -1.0;
    *Fb = F + sg * (cc * fabs(F) + P[P_FC]);
    *dFb = 1.0 + sg * cc * sgn;
}

static void g_sheath(Ctx *c, double xv, double *val, double *slope) {
    double t, R[4], K, Fb, dFb;
    int contact;
    if (!head(c, xv, &t, R, &contact, &K)) {
        c->sheath_ok = 0;
        *val = 0.0;  /* stops the outer solve; the caller sees sheath_ok */
        *slope = 1.0;
        return;
    }
    bound(c->P, R[0], c->sigma, &Fb, &dFb);
    *val = Fb - c->P[P_K1] * (c->sheath_du - xv);
    *slope = dFb * K + c->P[P_K1];
}

static void commit(Ctx *c, double t, const double R[4], int contact) {
    const double *P = c->P;
    double *S = c->S;
    double Fs, dFs;
    spring(c, t, &Fs, &dFs);
    if (P[P_HYST] != 0.0) {
        double H = P[P_HH];
        S[S_HSPRING] = fmin(fmax(S[S_HSPRING] + P[P_KH] * (t - S[S_TS]), -H), H);
    }
    S[S_TS] = t;
    S[S_P] = c->dl + t;
    S[S_FM] = R[3];
    S[S_FS] = Fs;
    S[S_FP] = R[2] + R[3];
    S[S_FD] = R[0];
    S[S_CONTACT] = contact;
    if (!contact || P[P_ATTACHED] == 0.0)
        S[S_FG] = 0.0;
    else
        S[S_FG] = P[P_G] * (R[0] - P[P_KR] * P[P_GAP]);
}

/* SimulatedPlant._solve */
static int solve(Ctx *c, double dl, double du) {
    const double *P = c->P;
    double *S = c->S;
    double t, R[4], K;
    int contact;
    c->dl = dl;
    if (P[P_SHEATH] == 0.0) {
        if (!head(c, du, &t, R, &contact, &K))
            return 0;
        commit(c, t, R, contact);
        S[S_FPROX] = R[0];
        return 1;
    }
    double k1 = P[P_K1], x = S[S_X];
    if (!head(c, x, &t, R, &contact, &K))
        return 0;
    double Fprox = k1 * (du - x);
    double b1, b_1, d;
    bound(P, R[0], 1, &b1, &d);
    bound(P, R[0], -1, &b_1, &d);
    int sigma = Fprox > b1 ? 1 : (Fprox < b_1 ? -1 : 0);
    if (sigma) {
        int it;
        c->sigma = sigma;
        c->sheath_du = du;
        c->sheath_ok = 1;
        int ok = root_increasing(g_sheath, c, x, 1e-10, &x, &it);
        if (!ok || !c->sheath_ok)
            return 0;
        if (!head(c, x, &t, R, &contact, &K))
            return 0;
        bound(P, R[0], sigma, &Fprox, &d);
    }
    S[S_X] = x;
    S[S_FPROX] = Fprox;
    commit(c, t, R, contact);
    return 1;
}

/* simulated._Driver.step; returns the newly hit limit (or 0) */
static int driver(const double *P, int base, double *S, int sbase, double cmd) {
    double h = P[P_H], tau = P[base], amax = P[base + 1];
    double tmin = P[base + 2], tmax = P[base + 3], backlash = P[base + 4];
    double v0 = S[sbase + 1], x0 = S[sbase], v1, dx;
    if (P[P_LAG] != 0.0) {
        if (tau > 0) {
            double a = exp(-h / tau);
            v1 = cmd + (v0 - cmd) * a;
            dx = cmd * h + (v0 - cmd) * tau * (1.0 - a);
        } else {
            v1 = cmd;
            dx = cmd * h;
        }
        double dv_max = amax * h;
        if (fabs(v1 - v0) > dv_max) {
            v1 = v0 + copysign(dv_max, v1 - v0);
            dx = 0.5 * (v0 + v1) * h;
        }
    } else {
        v1 = cmd;
        dx = cmd * h;
    }
    double x1 = x0 + dx;
    if (x1 > tmax) {
        x1 = tmax;
        v1 = fmin(v1, 0.0);
    } else if (x1 < tmin) {
        x1 = tmin;
        v1 = fmax(v1, 0.0);
    }
    int lim = x1 >= tmax ? 1 : (x1 <= tmin ? -1 : 0);
    int new_hit = (lim && lim != (int)S[sbase + 2]) ? lim : 0;
    S[sbase + 2] = lim;
    S[sbase] = x1;
    S[sbase + 1] = v1;
    double b = 0.5 * backlash;
    S[sbase + 3] = fmin(fmax(S[sbase + 3], x1 - b), x1 + b);
    return new_hit;
}

/* SimulatedPlant._check_grasp's conditions: would it raise an event? */
static int grasp_event(const Ctx *c, const double *P, const double *S) {
    if (P[P_ATTACHED] == 0.0)
        return 0;
    double Fg = S[S_FG], Fp = S[S_FP];
    if (Fg > P[P_BREAK])
        return 1;
    if (Fp > c->split && P[P_INTACT] != 0.0)
        return 1;
    return Fp > P[P_SLIP_F0] + P[P_SLIP_MU] * Fg;
}

/* n internal steps: state in/out (changed only on OK), t_s after each step in ts_out[n],
 * the largest Newton iteration count in *iters. */
int traction_plant_advance(const double *P, double *state, int n, double *ts_out, int *iters) {
    double S[S_COUNT];
    memcpy(S, state, sizeof S);
    Ctx c = {P, S, 0.0, 0.0, {P[P_TP0], P[P_TP1], P[P_TP2]}, 0, 0, 0.0, 1};
    c.am = P[P_AM];
    c.bm = P[P_BM];
    c.push = 0.0;
    c.split = P[P_SPLIT];
    for (int i = 0; i < n; i++) {
        if (P[P_BRIDGE] != 0.0) { /* bridge.py's _step, before the physics */
            double t = (P[P_K0] + i) * P[P_H];
            c.push = 0.0;
            if (P[P_CUTTING] != 0.0) {
                double frac = fmin(1.0, (t - P[P_CUT_T0]) / P[P_CUT_T]);
                S[S_W] = fmax(0.0, P[P_CUT_W0] - P[P_CUT_DEPTH] * frac);
                c.push = P[P_CUT_SIGN] * P[P_SCISSORS] * sin(M_PI * frac);
                if ((S[S_W] <= P[P_COLLAPSE_W] && P[P_ATTACHED] != 0.0) || frac >= 1.0)
                    return EVENT; /* the cut ends (or the piece is cut off) */
            }
            if (P[P_HELD] == 0.0 && P[P_ATTACHED] != 0.0 && S[S_FG] >= P[P_HOLD_FG] &&
                S[S_P] <= -P[P_GAP_MM] + 0.05)
                return EVENT; /* the jaws now hold it */
            double k = S[S_W] * P[P_SF];
            int relaxing = P[P_HELD] != 0.0 && P[P_CUT_OFF] == 0.0;
            c.am = relaxing ? P[P_RELAX_A] : 0.0;
            c.bm = relaxing ? P[P_RELAX_B] * k : 0.0;
            /* bridge.py: split_Fp_N * (strength_factor * max(w, 1e-9) ** exponent) */
            c.split = P[P_SPLIT_BASE] * (P[P_STRENGTH] * pow(fmax(S[S_W], 1e-9), P[P_STRENGTH_EXP]));
        }
        if (driver(P, P_L_TAU, S, S_L_POS, P[P_U1]))
            return EVENT;
        if (driver(P, P_U_TAU, S, S_U_POS, P[P_U2]))
            return EVENT;
        if (!solve(&c, S[S_L_OUT], S[S_U_OUT]))
            return NO_CONVERGENCE;
        S[S_FDFILT] = S[S_FPROX] + (S[S_FDFILT] - S[S_FPROX]) * P[P_GAUGE_A];
        if (grasp_event(&c, P, S))
            return EVENT;
        ts_out[i] = S[S_TS];
    }
    memcpy(state, S, sizeof S);
    *iters = c.iters_max;
    return OK;
}
