/* Dense strictly convex QP by the dual active-set method of Goldfarb and Idnani (1983).
 *
 *     minimize 1/2 x'Hx + g'x   subject to   lo_i <= a_i'x <= hi_i,  i = 0..m-1
 *
 * H (n x n, column-major, symmetric positive definite) is factored once per matrix change
 * (qpd_factor: H = L L', J = L^-T); each solve then starts from the unconstrained minimum
 * -H^-1 g and adds the most violated constraint until none is violated by more than tol,
 * keeping J'N = [R; 0] (N the active normals) by Givens rotations. A finite dual method: it
 * needs no warm start and no step-size tuning, and it returns the exact optimum of the active
 * set it ends on (to rounding), which is what makes it agree with a polished OSQP solution.
 *
 * Rows are given as At = A' (n x m column-major, i.e. A row-major: row i at At + i*n).
 * A bound beyond +-QPD_INF is absent. Self-contained C99, libm only; no allocation: the caller
 * passes a workspace of 2 n^2 + 6 n doubles and n ints.
 */
#include <math.h>
#include <string.h>

#define QPD_INF 1e19

enum { QPD_SOLVED = 0, QPD_MAX_ITER = 1, QPD_INFEASIBLE = 2, QPD_NOT_CONVEX = 3, QPD_NAN = 4 };


/* H = L L' (L overwrites a copy), then J = L^-T, upper triangular, stored column-major in J. */
static int qpd_factor(int n, const double *H, double *J, double *Lw) {
    int i, j, k;
    memcpy(Lw, H, sizeof(double) * n * n);
    for (j = 0; j < n; ++j) {
        double d = Lw[j + j * n];
        for (k = 0; k < j; ++k) d -= Lw[j + k * n] * Lw[j + k * n];
        if (!(d > 0.0) || !isfinite(d)) return QPD_NOT_CONVEX;
        d = sqrt(d);
        Lw[j + j * n] = d;
        for (i = j + 1; i < n; ++i) {
            double s = Lw[i + j * n];
            for (k = 0; k < j; ++k) s -= Lw[i + k * n] * Lw[j + k * n];
            Lw[i + j * n] = s / d;
        }
    }
    /* Linv = L^-1 (lower), J = Linv' (upper): solve L X = I column by column. */
    memset(J, 0, sizeof(double) * n * n);
    for (j = 0; j < n; ++j) {   /* column j of Linv -> row j of J */
        for (i = j; i < n; ++i) {
            double s = (i == j) ? 1.0 : 0.0;
            for (k = j; k < i; ++k) s -= Lw[i + k * n] * J[j + k * n];
            J[j + i * n] = s / Lw[i + i * n];
        }
    }
    return QPD_SOLVED;
}

/* Euclidean norm of each row (constraint violations are compared in these units). */
static void qpd_row_norms(int n, int m, const double *At, double *rnorm) {
    int i, k;
    for (i = 0; i < m; ++i) {
        double s = 0.0;
        for (k = 0; k < n; ++k) s += At[(size_t)i * n + k] * At[(size_t)i * n + k];
        rnorm[i] = sqrt(s);
    }
}

/* Rotate so that (a, b) -> (h, 0); apply the same rotation to columns c1, c2 of J. */
static void qpd_givens(int n, double *J, int c1, int c2, double *a, double *b) {
    double h = hypot(*a, *b), c, s;
    int i;
    if (h == 0.0) return;
    c = *a / h;
    s = *b / h;
    *a = h;
    *b = 0.0;
    for (i = 0; i < n; ++i) {
        double x = J[i + c1 * n], y = J[i + c2 * n];
        J[i + c1 * n] = c * x + s * y;
        J[i + c2 * n] = -s * x + c * y;
    }
}

/* Normal and right-hand side of constraint k: k = 2i is a_i'x >= lo_i, k = 2i+1 is
 * -a_i'x >= -hi_i. */
static double qpd_dot_row(int n, const double *At, int k, const double *v) {
    const double *a = At + (size_t)(k >> 1) * n;
    double s = 0.0;
    int i;
    for (i = 0; i < n; ++i) s += a[i] * v[i];
    return (k & 1) ? -s : s;
}

/* Solve. J (from qpd_factor) is overwritten during the solve: the caller passes a copy made
 * from J0. On return x holds the solution, *iter the number of constraint additions and drops,
 * lam (m) the multipliers per row (positive: lower bound active, negative: upper). */
static int qpd_active(const int *act, int q, int k) {
    int i;
    for (i = 0; i < q; ++i)
        if (act[i] == k) return 1;
    return 0;
}

/* Right-hand side b_k of constraint k (n_k'x >= b_k). */
static double qpd_rhs(const double *lo, const double *hi, int k) {
    return (k & 1) ? -hi[k >> 1] : lo[k >> 1];
}

/* Add constraint p to the factorization (J, R, q) without a step: d = J'n_p, rotate
 * d[q+1..n-1] into d[q], R's column q = d[0..q]. Used to prepare a starting active set. */
static void qpd_add(int n, double *J, double *R, int *act, int *q, const double *At, int p,
                    double *d) {
    const double *a = At + (size_t)(p >> 1) * n;
    double sg = (p & 1) ? -1.0 : 1.0;
    int i, k;
    for (i = 0; i < n; ++i) {
        double s = 0.0;
        for (k = 0; k < n; ++k) s += J[k + i * n] * a[k];
        d[i] = sg * s;
    }
    for (i = n - 1; i > *q; --i) qpd_givens(n, J, i - 1, i, &d[i - 1], &d[i]);
    for (i = 0; i <= *q; ++i) R[i + *q * n] = d[i];
    act[*q] = p;
    ++*q;
}

/* Solve. J0 = L^-T from qpd_factor (cold start: the unconstrained minimum). A prepared start
 * (Jw, Rw, actw, qw from qpd_add on J0; qw = 0 for none) is used when its multipliers at the
 * equality-constrained minimum are all >= 0 (dual feasible), else the cold start. On return x
 * holds the solution, *iter the number of constraint additions and drops, lam (m) the
 * multipliers per row (positive: lower bound active, negative: upper). */
static int qpd_solve(int n, int m, const double *J0, const double *Jw, const double *Rw,
                     const int *actw, int qw, const double *g, const double *At,
                     const double *rnorm, const double *lo, const double *hi, double tol,
                     int max_iter, double *x, double *lam, int *iter, double *w, int *iw) {
    double *J = w, *R = w + n * n, *d = R + n * n, *z = d + n, *r = z + n, *u = r + n,
           *tmp = u + n;
    int *act = iw;
    int q = 0, it = 0, i, j, k;
    if (qw > 0) {
        /* x = J1 R^-T b - J2 J2' g,  u = R^-1 (R^-T b + J1' g) */
        memcpy(J, Jw, sizeof(double) * n * n);
        memcpy(R, Rw, sizeof(double) * n * n);
        for (i = 0; i < n; ++i) {
            double s = 0.0;
            for (k = 0; k < n; ++k) s += J[k + i * n] * g[k];
            tmp[i] = s; /* J'g */
        }
        for (i = 0; i < qw; ++i) { /* a = R^-T b: forward substitution */
            double s = qpd_rhs(lo, hi, actw[i]);
            for (k = 0; k < i; ++k) s -= R[k + i * n] * d[k];
            d[i] = s / R[i + i * n];
        }
        for (i = 0; i < n; ++i) {
            double s = 0.0;
            for (k = 0; k < qw; ++k) s += J[i + k * n] * d[k];
            for (k = qw; k < n; ++k) s -= J[i + k * n] * tmp[k];
            x[i] = s;
        }
        for (i = qw - 1; i >= 0; --i) {
            double s = d[i] + tmp[i];
            for (k = i + 1; k < qw; ++k) s -= R[i + k * n] * u[k];
            u[i] = s / R[i + i * n];
        }
        q = qw;
        for (i = 0; i < qw; ++i) {
            act[i] = actw[i];
            if (!(u[i] >= 0.0)) q = 0;
        }
    }
    if (q == 0) {
        memcpy(J, J0, sizeof(double) * n * n);
        /* x = -J J' g */
        for (i = 0; i < n; ++i) {
            double s = 0.0;
            for (k = 0; k < n; ++k) s += J[k + i * n] * g[k];
            tmp[i] = s;
        }
        for (i = 0; i < n; ++i) {
            double s = 0.0;
            for (k = 0; k < n; ++k) s += J[i + k * n] * tmp[k];
            x[i] = -s;
        }
    }
    for (;;) {
        /* most violated constraint, in units of its row norm */
        int p = -1;
        double worst = -tol, sp;
        for (i = 0; i < m; ++i) {
            const double *a = At + (size_t)i * n;
            double ax = 0.0, nrm = rnorm[i];
            int c;
            if (nrm == 0.0) continue;
            for (c = 0; c < n; ++c) ax += a[c] * x[c];
            if (!isfinite(ax)) return QPD_NAN;
            if (lo[i] > -QPD_INF && (ax - lo[i]) / nrm < worst && !qpd_active(act, q, 2 * i)) {
                worst = (ax - lo[i]) / nrm;
                p = 2 * i;
            }
            if (hi[i] < QPD_INF && (hi[i] - ax) / nrm < worst && !qpd_active(act, q, 2 * i + 1)) {
                worst = (hi[i] - ax) / nrm;
                p = 2 * i + 1;
            }
        }
        if (p < 0) break;
        {
            double uplus = 0.0;
            double bp = qpd_rhs(lo, hi, p);
            for (;;) {
                double t1 = INFINITY, t2 = INFINITY, t, zn;
                int kdrop = -1;
                if (++it > max_iter) {
                    *iter = it - 1;
                    return QPD_MAX_ITER;
                }
                /* d = J' n_p */
                {
                    const double *a = At + (size_t)(p >> 1) * n;
                    double sg = (p & 1) ? -1.0 : 1.0;
                    for (i = 0; i < n; ++i) {
                        double s = 0.0;
                        for (k = 0; k < n; ++k) s += J[k + i * n] * a[k];
                        d[i] = sg * s;
                    }
                }
                /* z = J2 d2, r = R^-1 d1 */
                for (i = 0; i < n; ++i) {
                    double s = 0.0;
                    for (k = q; k < n; ++k) s += J[i + k * n] * d[k];
                    z[i] = s;
                }
                for (i = q - 1; i >= 0; --i) {
                    double s = d[i];
                    for (k = i + 1; k < q; ++k) s -= R[i + k * n] * r[k];
                    r[i] = s / R[i + i * n];
                }
                for (i = 0; i < q; ++i)
                    if (r[i] > 0.0 && u[i] / r[i] < t1) {
                        t1 = u[i] / r[i];
                        kdrop = i;
                    }
                zn = qpd_dot_row(n, At, p, z);
                sp = qpd_dot_row(n, At, p, x) - bp;
                if (fabs(zn) > 1e-14 * (1.0 + fabs(sp))) t2 = -sp / zn;
                if (t2 < 0.0) t2 = 0.0; /* rounding: never step backwards */
                t = t1 < t2 ? t1 : t2;
                if (isinf(t)) {
                    *iter = it;
                    return QPD_INFEASIBLE;
                }
                if (!isinf(t2))
                    for (i = 0; i < n; ++i) x[i] += t * z[i];
                for (i = 0; i < q; ++i) u[i] -= t * r[i];
                uplus += t;
                if (t == t2) { /* full step: add p */
                    for (i = n - 1; i > q; --i) qpd_givens(n, J, i - 1, i, &d[i - 1], &d[i]);
                    for (i = 0; i <= q; ++i) R[i + q * n] = d[i];
                    u[q] = uplus;
                    act[q] = p;
                    ++q;
                    break;
                }
                /* partial step: drop kdrop, restore R's triangle */
                for (j = kdrop; j < q - 1; ++j) {
                    for (i = 0; i <= j + 1; ++i) R[i + j * n] = R[i + (j + 1) * n];
                    u[j] = u[j + 1];
                    act[j] = act[j + 1];
                }
                --q;
                for (j = kdrop; j < q; ++j) {
                    double *a = &R[j + j * n], *b = &R[j + 1 + j * n];
                    double h = hypot(*a, *b), c, s;
                    if (h != 0.0) {
                        c = *a / h;
                        s = *b / h;
                        for (k = j; k < q; ++k) {
                            double x1 = R[j + k * n], y1 = R[j + 1 + k * n];
                            R[j + k * n] = c * x1 + s * y1;
                            R[j + 1 + k * n] = -s * x1 + c * y1;
                        }
                        for (i = 0; i < n; ++i) {
                            double x1 = J[i + j * n], y1 = J[i + (j + 1) * n];
                            J[i + j * n] = c * x1 + s * y1;
                            J[i + (j + 1) * n] = -s * x1 + c * y1;
                        }
                    }
                    R[j + 1 + j * n] = 0.0;
                }
            }
        }
    }
    for (i = 0; i < m; ++i) lam[i] = 0.0;
    for (i = 0; i < q; ++i) lam[act[i] >> 1] += (act[i] & 1) ? -u[i] : u[i];
    *iter = it;
    return QPD_SOLVED;
}
