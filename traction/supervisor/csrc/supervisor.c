/* The safety supervisor's per-cycle checks and command shaping, in C: the twin of
 * traction/supervisor/core.py (the readable reference, kept and tested
 * against this). Python keeps what is not a number: the sanitizing of a measurement and an
 * estimate of any type, the controller's output judged (a Command, an exception, garbage),
 * the sequence numbers compared, and the events' texts. This file keeps the state (every
 * window, every condition's on/since/last seen/latched) and reports each condition that
 * starts or clears as a record of numbers, from which Python makes the event.
 *
 * Every expression keeps the reference's order of operations, and Python's max/min (the
 * first argument unless a later one is strictly greater/smaller), compiled without fused
 * multiply-adds (-ffp-contract=off), so the two agree to the last bit: libm's exp, log1p and
 * sqrt are what Python's math calls (the norm is sqrt(a a + b b) in both: Python's own
 * math.hypot rounds differently from libm's).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* the conditions, in the order of traction.supervisor.settings.CONDITIONS */
enum {
    C_controller_repeated_errors, C_grasp_lost, C_pull_without_force, C_sensor_inconsistent,
    C_time_backwards, C_sequence_restart, C_command_mismatch, C_travel_end, C_time_jump,
    C_Fg_over_limit, C_Fp_over_limit, C_sensor_invalid, C_gauge_saturated, C_camera_stale,
    C_camera_frozen, C_gauge_stuck, C_gauge_noisy, C_frames_lost, C_spring_over_range,
    C_spring_under_range, C_force_jump, C_controller_error, C_controller_garbage,
    C_camera_out_of_order, C_deadline_overruns, C_operator_pause, C_operator_abort,
    C_gauge_drift, C_zero_refused, C_zero_untrusted, C_controller_fallback, C_frame_gap, C_camera_degraded, C_deadline_overrun,
    C_speed_scaled, C_move_limited, C_travel_guard, C_force_bound, NCOND
};
static const char *NAMES[NCOND] = {
    "controller_repeated_errors", "grasp_lost", "pull_without_force", "sensor_inconsistent",
    "time_backwards", "sequence_restart", "command_mismatch", "travel_end", "time_jump",
    "Fg_over_limit", "Fp_over_limit", "sensor_invalid", "gauge_saturated", "camera_stale",
    "camera_frozen", "gauge_stuck", "gauge_noisy", "frames_lost", "spring_over_range",
    "spring_under_range", "force_jump", "controller_error", "controller_garbage",
    "camera_out_of_order", "deadline_overruns", "operator_pause", "operator_abort",
    "gauge_drift", "zero_refused", "zero_untrusted", "controller_fallback", "frame_gap", "camera_degraded", "deadline_overrun",
    "speed_scaled", "move_limited", "travel_guard", "force_bound"};

/* settings, in the order of traction.supervisor.compiled.SETTINGS */
enum {
    S_v1_max, S_v2_max, S_a1_max, S_a2_max, S_dl_min, S_dl_max, S_du_min, S_du_max,
    S_Fg_max_N, S_Fp_max_N, S_Fs_min, S_Fs_max, S_gauge_range, S_release, S_backoff,
    S_camera_stale, S_camera_frozen_frames, S_gauge_stuck_periods, S_gauge_noise,
    S_camera_drop_frac, S_jump, S_grasp_lost_N, S_grasp_lost_s, S_deadline, S_overrun_latch,
    S_latch_after, S_clear_s, S_time_jump_s, S_command_tol, S_command_window, S_travel_margin,
    S_cable_mm_per_N, S_cable_residual, S_cable_window, S_cable_dF, S_cable_arm,
    S_pull_slack_mm, S_pull_slack_N, S_force_filter, S_stiffening, S_filter_margin,
    S_stop_lag, S_T, S_ks, S_kt, NSET
};

/* the measurement and the estimate, as the step takes them (traction...compiled.INPUTS) */
enum {
    I_t, I_time_s, I_Fd, I_ts, I_cam_id, I_cam_time, I_dl, I_du, I_u1a, I_u2a, I_flags,
    I_eFg, I_eFp, I_eFs, I_eFd, I_edp, I_ets, I_ekt, I_ehealthy, I_garbage, I_cmd_kind,
    I_u1, I_u2, I_compute, I_fallback, I_pulls, NIN
};
enum { K_COMMAND = 0, K_EXCEPTION = 1, K_GARBAGE = 2, K_NOT_ADMITTED = 3 };
/* reactions as mode codes (traction.supervisor.settings.MODE_CODES; 0: logged only) */
enum { R_LOG = 0, R_HOLD = 1, R_BACKOFF = 2, R_RELEASE = 3, R_STOP = 4 };

#define F_GAUGE_SATURATED 1LL
#define F_NOT_OWN (8LL | 16LL | 32LL | 64LL | 256LL | 65536LL)
#define F_STALE 65536LL
#define F_SEQ_GAP 131072LL
#define NV 6          /* cause values per event record */
#define REC (4 + NV)  /* an event record: kind (0 on, 1 cleared), condition, t, since, v */
#define MAXEV 256

typedef struct {
    double *d;
    int w, cap, head, n, maxlen; /* maxlen 0: unbounded (grows) */
} Ring;

static int ring_init(Ring *r, int w, int cap, int maxlen) {
    r->w = w;
    r->cap = cap;
    r->head = r->n = 0;
    r->maxlen = maxlen;
    r->d = (double *)malloc(sizeof(double) * (size_t)w * (size_t)cap);
    return r->d != NULL;
}
static double *ring_at(Ring *r, int i) { /* i < 0: from the end */
    if (i < 0) i += r->n;
    return r->d + (size_t)r->w * (size_t)((r->head + i) % r->cap);
}
static void ring_pop(Ring *r) {
    r->head = (r->head + 1) % r->cap;
    r->n--;
}
static int ring_push(Ring *r, double a, double b, double c) {
    if (r->maxlen && r->n == r->maxlen) ring_pop(r);
    if (r->n == r->cap) { /* grow, unrolled in order */
        int cap = r->cap * 2;
        double *d = (double *)malloc(sizeof(double) * (size_t)r->w * (size_t)cap);
        if (!d) return 0;
        for (int i = 0; i < r->n; i++) memcpy(d + (size_t)r->w * i, ring_at(r, i), sizeof(double) * r->w);
        free(r->d);
        r->d = d;
        r->cap = cap;
        r->head = 0;
    }
    double *x = r->d + (size_t)r->w * (size_t)((r->head + r->n) % r->cap);
    x[0] = a;
    if (r->w > 1) x[1] = b;
    if (r->w > 2) x[2] = c;
    r->n++;
    return 1;
}
static void ring_clear(Ring *r) { r->head = r->n = 0; }

typedef struct {
    double s[NSET];
    int reaction[NCOND];
    /* conditions */
    int active[NCOND], latched[NCOND];
    double since[NCOND], last_seen[NCOND];
    /* state */
    double u_prev[2];
    long long exc_run, overrun_run;
    int has_prev;
    double prev_id, prev_ts, prev_Fd;
    long long same_ts, same_fd;
    int moved_same;
    Ring frames, fd, d2, gaps, hist, sent, uf, cable, pull, ahead;
    int frac_valid;
    double frac;
    int has_collapse;
    double collapse_since;
    int has_t_last;
    double t_last;
    int has_key;
    long long cam_odd;
    double key_id, key_t;
    double k_obs;
    int limited, letting_go, mode, overrode, oom;
    double t_admitted;
    /* the events since the last drain */
    int nev;
    double ev[MAXEV * REC];
} Sup;

static double pymax(double a, double b) { return b > a ? b : a; }
static double pymin(double a, double b) { return b < a ? b : a; }

static void emit(Sup *S, int kind, int c, double t, double since, const double *v) {
    if (S->nev >= MAXEV) return; /* (never: at most one record per condition and call) */
    double *e = S->ev + (size_t)REC * S->nev++;
    e[0] = kind;
    e[1] = c;
    e[2] = t;
    e[3] = since;
    for (int i = 0; i < NV; i++) e[4 + i] = v ? v[i] : 0.0;
}

/* Supervisor._set */
static void set(Sup *S, double t, int c, int on, double v0, double v1, double v2, double v3) {
    if (on) {
        S->last_seen[c] = t;
        if (!S->active[c]) {
            double v[NV] = {v0, v1, v2, v3, 0.0, 0.0};
            S->active[c] = 1;
            S->since[c] = t;
            emit(S, 0, c, t, t, v);
            if (S->reaction[c] == R_STOP) S->latched[c] = 1;
        }
    } else if (S->active[c] && !S->latched[c]) {
        double clear = S->reaction[c] != R_LOG ? S->s[S_clear_s] : 1.0;
        if (t - S->last_seen[c] >= clear) {
            S->active[c] = 0;
            emit(S, 1, c, t, S->since[c], NULL);
        }
    }
}

void traction_sup_reset(Sup *S) {
    S->u_prev[0] = S->u_prev[1] = 0.0;
    for (int c = 0; c < NCOND; c++) {
        S->active[c] = S->latched[c] = 0;
        S->since[c] = S->last_seen[c] = 0.0;
    }
    S->exc_run = S->overrun_run = 0;
    S->has_prev = 0;
    S->same_ts = S->same_fd = S->moved_same = 0;
    ring_clear(&S->frames);
    ring_clear(&S->fd);
    ring_clear(&S->d2);
    ring_clear(&S->gaps);
    ring_clear(&S->hist);
    ring_clear(&S->sent);
    ring_clear(&S->uf);
    ring_clear(&S->cable);
    ring_clear(&S->pull);
    ring_clear(&S->ahead);
    ring_push(&S->sent, -INFINITY, 0.0, 0.0); /* the resting state first */
    S->frac_valid = 0;
    S->frac = 0.0;
    S->has_collapse = 0;
    S->has_t_last = 0;
    S->has_key = S->cam_odd = 0;
    S->k_obs = 0.0;
    S->limited = S->letting_go = S->mode = S->overrode = S->oom = 0;
    S->t_admitted = 0.0;
    S->nev = 0;
}

void traction_sup_free(Sup *S) {
    if (!S) return;
    Ring *r[] = {&S->frames, &S->fd, &S->d2, &S->gaps, &S->hist,
                 &S->sent, &S->uf, &S->cable, &S->pull, &S->ahead};
    for (int i = 0; i < 10; i++) free(r[i]->d);
    free(S);
}

static int cap(const Sup *S, double span) { return (int)pymin(2 * span / S->s[S_T], 1e8) + 16; }

Sup *traction_sup_new(const double *settings, const int *reactions) {
    Sup *S = (Sup *)calloc(1, sizeof(Sup));
    if (!S) return NULL;
    memcpy(S->s, settings, sizeof(S->s));
    memcpy(S->reaction, reactions, sizeof(S->reaction));
    /* the time windows bounded at twice their span in periods (Supervisor._window_cap) */
    int c1 = cap(S, 1.0), c01 = cap(S, 0.1), cw = cap(S, S->s[S_command_window]);
    int cc = cap(S, S->s[S_cable_window]);
    int ok = ring_init(&S->frames, 2, 128, 128) && ring_init(&S->fd, 1, 50, 50) &&
             ring_init(&S->d2, 1, 48, 48) && ring_init(&S->gaps, 1, 64, c1) &&
             ring_init(&S->hist, 3, 256, c01) && ring_init(&S->sent, 3, 256, cw) &&
             ring_init(&S->uf, 3, 2048, c1) && ring_init(&S->cable, 3, 256, cc) &&
             ring_init(&S->pull, 3, 2048, c1) && ring_init(&S->ahead, 1, 8, 0);
    if (!ok) {
        traction_sup_free(S);
        return NULL;
    }
    traction_sup_reset(S);
    return S;
}

int traction_sup_sizes(int *ncond, int *nset, int *nin, int *rec) {
    *ncond = NCOND;
    *nset = NSET;
    *nin = NIN;
    *rec = REC;
    return MAXEV;
}
const char *traction_sup_name(int c) { return (c >= 0 && c < NCOND) ? NAMES[c] : ""; }

/* Supervisor.admit, after Python's sanitizing: ``restart`` is Python's comparison of the
 * sequence numbers (seq_last, seq given for the event). 1: admitted. */
int traction_sup_admit(Sup *S, double t, int restart, double seq_last, double seq) {
    int ok_t = isfinite(t);
    if (!S->has_t_last) {
        int ok = ok_t;
        if (ok) {
            S->t_last = t;
            S->has_t_last = 1;
        }
        set(S, ok_t ? t : 0.0, C_time_jump, !ok, 0.0, t, 0.0, 0.0);
        return ok;
    }
    double tl = S->t_last, now = ok_t ? t : tl, te = tl + S->s[S_T];
    int back = ok_t && t < tl - 1e-9;
    set(S, te, C_time_backwards, back, tl, t, 0.0, 0.0);
    set(S, te, C_sequence_restart, restart, seq_last, seq, 0.0, 0.0);
    double js = S->s[S_time_jump_s];
    int jump = !ok_t || t - tl > js;
    if (jump && ok_t) {
        if (S->ahead.n) {
            double dt = t - ring_at(&S->ahead, -1)[0];
            if (!(0.0 < dt && dt <= js)) ring_clear(&S->ahead);
        }
        if (!ring_push(&S->ahead, t, 0, 0)) S->oom = 1;
        if (S->ahead.n >= 3) {
            ring_clear(&S->ahead);
            jump = 0;
        }
    } else {
        ring_clear(&S->ahead);
    }
    set(S, te, C_time_jump, jump, 1.0, tl, t, 0.0);
    if (jump || back || restart) return 0;
    S->t_last = now;
    return 1;
}

/* an operator's or the drift monitor's request (Supervisor.request; Python checked the name) */
void traction_sup_request(Sup *S, double t, int c, int on) {
    if (on && c == C_operator_abort) S->letting_go = 1;
    if (on) {
        set(S, t, c, 1, 0, 0, 0, 0);
    } else if (S->active[c]) {
        S->active[c] = 0;
        emit(S, 1, c, t, S->since[c], NULL);
    }
}

/* ------------------------------------------------------------------ the checks */
static void check_applied(Sup *S, double t, const double *in) {
    const double *s = S->s;
    int bad = 0;
    while (S->sent.n > 1 && ring_at(&S->sent, 1)[0] < t - s[S_command_window]) ring_pop(&S->sent);
    long long flags = (long long)in[I_flags];
    if (!(flags & F_NOT_OWN)) {
        for (int i = 0; i < 2; i++) {
            double a = in[I_u1a + i], lo = ring_at(&S->sent, 0)[i + 1], hi = lo;
            for (int j = 1; j < S->sent.n; j++) {
                double u = ring_at(&S->sent, j)[i + 1];
                lo = pymin(lo, u);
                hi = pymax(hi, u);
            }
            if (!(isfinite(a) && lo - s[S_command_tol] <= a && a <= hi + s[S_command_tol])) bad = 1;
        }
    }
    double *last = ring_at(&S->sent, -1);
    set(S, t, C_command_mismatch, bad, in[I_u1a], in[I_u2a], last[1], last[2]);
}

static void check_travel(Sup *S, double t, const double *in) {
    const double *s = S->s;
    double e = s[S_travel_margin];
    int at = 0;
    double x = in[I_dl], lo = s[S_dl_min], hi = s[S_dl_max];
    if (isfinite(x) && ((lo - 1 <= x && x <= lo + e) || (hi - e <= x && x <= hi + 1))) at |= 1;
    x = in[I_du], lo = s[S_du_min], hi = s[S_du_max];
    if (isfinite(x) && ((lo - 1 <= x && x <= lo + e) || (hi - e <= x && x <= hi + 1))) at |= 2;
    set(S, t, C_travel_end, at != 0, (double)at, 0, 0, 0);
}

static void check_cable(Sup *S, double t, const double *in) {
    const double *s = S->s;
    double du = in[I_du], Fd = in[I_Fd];
    if (!(isfinite(du) && isfinite(Fd))) return;
    if (!ring_push(&S->uf, t, du, Fd)) S->oom = 1;
    while (S->uf.n && ring_at(&S->uf, 0)[0] < t - 1.0) ring_pop(&S->uf);
    int armed = Fd > s[S_cable_arm];
    double id = in[I_cam_id];
    int isnew = S->has_prev && id >= 0 && id != S->prev_id;
    if (!armed) {
        ring_clear(&S->cable);
    } else if (isnew && isfinite(in[I_ts]) && isfinite(in[I_cam_time])) {
        double c = in[I_cam_time];
        double *near = ring_at(&S->uf, 0), best = fabs(near[0] - c); /* the first of equals */
        for (int j = 1; j < S->uf.n; j++) {
            double *x = ring_at(&S->uf, j), d = fabs(x[0] - c);
            if (d < best) best = d, near = x;
        }
        if (!ring_push(&S->cable, c, near[1] - in[I_ts] - s[S_cable_mm_per_N] * near[2], near[2]))
            S->oom = 1;
    }
    while (S->cable.n && ring_at(&S->cable, 0)[0] < t - s[S_cable_window]) ring_pop(&S->cable);
    double moved = 0.0;
    Ring *cb = &S->cable;
    if (cb->n >= 10 && ring_at(cb, -1)[0] - ring_at(cb, 0)[0] > 0.5 * s[S_cable_window] &&
        fabs(ring_at(cb, -1)[2] - ring_at(cb, 0)[2]) < s[S_cable_dF]) {
        double a = 0.0, b = 0.0;
        for (int j = cb->n - 5; j < cb->n; j++) a += ring_at(cb, j)[1];
        for (int j = 0; j < 5; j++) b += ring_at(cb, j)[1];
        moved = a / 5 - b / 5;
    }
    set(S, t, C_sensor_inconsistent, fabs(moved) > s[S_cable_residual], moved, 0, 0, 0);
}

static int same_time(double a, double b) { return a == b || (isnan(a) && isnan(b)); }

static void check_inputs(Sup *S, double t, const double *in) {
    const double *s = S->s;
    double Fd = in[I_Fd], dl = in[I_dl], du = in[I_du], ts = in[I_ts], id = in[I_cam_id];
    int bad = (!isfinite(Fd)) | (!isfinite(dl)) << 1 | (!isfinite(du)) << 2;
    if (id >= 0 && !isfinite(ts)) bad |= 8;
    int rng = 0;
    if (isfinite(dl) && !(s[S_dl_min] - 1 <= dl && dl <= s[S_dl_max] + 1)) rng |= 1;
    if (isfinite(du) && !(s[S_du_min] - 1 <= du && du <= s[S_du_max] + 1)) rng |= 2;
    /* an estimate called healthy whose forces are not numbers is not (the force limits and
       the filter skip what is not a number) */
    int est_ok = in[I_ehealthy] != 0 && isfinite(in[I_eFg]) && isfinite(in[I_eFp]);
    set(S, t, C_sensor_invalid, bad || rng || in[I_garbage] != 0 || !est_ok, (double)bad,
        (double)rng, 0, 0);
    long long flags = (long long)in[I_flags];
    int sat = (flags & F_GAUGE_SATURATED) || (isfinite(Fd) && fabs(Fd) >= s[S_gauge_range]);
    set(S, t, C_gauge_saturated, sat, Fd, 0, 0, 0);
    double age = in[I_time_s] - in[I_cam_time];
    set(S, t, C_camera_stale, isfinite(age) && age > s[S_camera_stale], age, 0, 0, 0);
    int backwards = 0;
    double before = 0.0;
    if (S->has_prev && id != S->prev_id) {
        S->same_ts = ts == S->prev_ts ? S->same_ts + 1 : 0;
        backwards = S->frames.n && id < ring_at(&S->frames, -1)[0];
        if (S->frames.n) before = ring_at(&S->frames, -1)[0];
        if (!ring_push(&S->frames, id, t, 0)) S->oom = 1;
        S->frac_valid = 0;
    }
    set(S, t, C_camera_out_of_order, backwards, id, before, 0, 0);
    while (S->frames.n && ring_at(&S->frames, 0)[1] < t - 2.0) {
        ring_pop(&S->frames);
        S->frac_valid = 0;
    }
    double frac;
    if (S->frames.n >= 2) {
        if (!S->frac_valid) { /* distinct ids over the window's id range */
            int n = S->frames.n, distinct = 0;
            double lo = ring_at(&S->frames, 0)[0], hi = lo;
            for (int i = 0; i < n; i++) {
                double x = ring_at(&S->frames, i)[0];
                int seen = 0;
                for (int j = 0; j < i && !seen; j++) seen = ring_at(&S->frames, j)[0] == x;
                distinct += !seen;
                if (x < lo) lo = x;
                if (x > hi) hi = x;
            }
            double span = hi - lo + 1;
            S->frac = pymin(pymax(1.0 - (double)distinct / span, 0.0), 1.0);
            S->frac_valid = 1;
        }
        frac = S->frac;
    } else {
        frac = age <= s[S_camera_stale] ? 0.0 : 1.0;
    }
    set(S, t, C_camera_degraded, frac > s[S_camera_drop_frac], frac, 0, 0, 0);
    int moving = pymax(fabs(in[I_u1a]), fabs(in[I_u2a])) > 0.05;
    if (S->has_prev) {
        if (Fd == S->prev_Fd) {
            S->same_fd += 1;
            S->moved_same = S->moved_same || moving;
        } else {
            S->same_fd = 0;
            S->moved_same = moving;
        }
    }
    set(S, t, C_gauge_stuck, S->same_fd >= s[S_gauge_stuck_periods] && S->moved_same, Fd,
        (double)S->same_fd, 0, 0);
    if (isfinite(Fd)) {
        ring_push(&S->fd, Fd, 0, 0);
        if (S->fd.n >= 3)
            ring_push(&S->d2, ring_at(&S->fd, -1)[0] - 2 * ring_at(&S->fd, -2)[0] + ring_at(&S->fd, -3)[0], 0, 0);
    }
    if (S->fd.n >= 30) {
        double acc = 0.0;
        for (int i = 0; i < S->d2.n; i++) {
            double x = ring_at(&S->d2, i)[0];
            acc += x * x;
        }
        double rms = sqrt(acc / S->d2.n / 6.0);
        set(S, t, C_gauge_noisy, rms > s[S_gauge_noise], rms, 0, 0, 0);
    }
    double ct = in[I_cam_time];
    if (S->has_key && id >= 0 && !(id == S->key_id && same_time(ct, S->key_t))) {
        int odd = (id == S->key_id) != same_time(ct, S->key_t);
        S->cam_odd = odd ? S->cam_odd + 1 : 0;
    }
    S->has_key = 1;
    S->key_id = id;
    S->key_t = ct;
    int fz = S->same_ts >= s[S_camera_frozen_frames];
    set(S, t, C_camera_frozen, fz || S->cam_odd >= 3, fz ? 0.0 : 1.0, (double)S->same_ts, ts, id);
    check_applied(S, t, in);
    check_travel(S, t, in);
    check_cable(S, t, in);
    int gap = (flags & F_SEQ_GAP) != 0, stale = (flags & F_STALE) != 0;
    if (gap && !ring_push(&S->gaps, t, 0, 0)) S->oom = 1;
    while (S->gaps.n && ring_at(&S->gaps, 0)[0] < t - 1.0) ring_pop(&S->gaps);
    set(S, t, C_frame_gap, gap, (double)S->gaps.n, 0, 0, 0);
    set(S, t, C_frames_lost, stale, 0, 0, 0, 0);
    S->has_prev = 1;
    S->prev_id = id;
    S->prev_ts = ts;
    S->prev_Fd = Fd;
}

static void check_forces(Sup *S, double t, const double *in) {
    const double *s = S->s;
    double Fg = in[I_eFg], Fp = in[I_eFp], Fs = in[I_eFs], dp = in[I_edp];
    if (!(isfinite(Fg) && isfinite(Fp))) return;
    set(S, t, C_Fg_over_limit, Fg > s[S_Fg_max_N], Fg, 0, 0, 0);
    set(S, t, C_Fp_over_limit, Fp > s[S_Fp_max_N], Fp, 0, 0, 0);
    set(S, t, C_spring_over_range, Fs > s[S_Fs_max], Fs, 0, 0, 0);
    set(S, t, C_spring_under_range, Fs < s[S_Fs_min], Fs, 0, 0, 0);
    if (!ring_push(&S->hist, t, Fp, dp)) S->oom = 1;
    while (S->hist.n && ring_at(&S->hist, 0)[0] < t - 0.1 - 1e-9) ring_pop(&S->hist);
    double *h = ring_at(&S->hist, 0), t0 = h[0], fp0 = h[1], dp0 = h[2];
    double unexplained = (Fp - fp0) - s[S_kt] * (dp - dp0);
    set(S, t, C_force_jump, fabs(unexplained) > s[S_jump] && (Fp - fp0) > 0, Fp - fp0, t - t0,
        s[S_kt] * (dp - dp0), 0);
    double gl = s[S_grasp_lost_N];
    int collapsed = fp0 > gl && fp0 - Fp > gl && Fp < 0.5 * fp0 && dp >= dp0 - 0.05;
    collapsed = collapsed && !S->letting_go;
    if (!collapsed) {
        S->has_collapse = 0;
    } else if (!S->has_collapse) {
        S->has_collapse = 1;
        S->collapse_since = t;
    }
    set(S, t, C_grasp_lost, collapsed && t - S->collapse_since >= s[S_grasp_lost_s] - 1e-9, fp0,
        Fp, t - t0, 0);
}

static void check_pull(Sup *S, double t, const double *in) {
    const double *s = S->s;
    double x = in[I_dl] + in[I_ets], Fp = in[I_eFp];
    if (!(in[I_pulls] != 0 && isfinite(x) && isfinite(Fp))) {
        ring_clear(&S->pull);
        return;
    }
    if (!ring_push(&S->pull, t, x, Fp)) S->oom = 1;
    while (S->pull.n && ring_at(&S->pull, 0)[0] < t - 1.0 - 1e-9) ring_pop(&S->pull);
    double *p0 = ring_at(&S->pull, 0), t0 = p0[0], x0 = p0[1], f0 = p0[2];
    double dx = x - x0, df = Fp - f0;
    S->k_obs *= exp(-s[S_T] / 10.0);
    if (dx > 0.2 && df > 0) S->k_obs = pymax(S->k_obs, pymin(df / dx, 5.0));
    double fmax = INFINITY;
    if (dx > s[S_pull_slack_mm]) {
        fmax = ring_at(&S->pull, 0)[2];
        for (int j = 1; j < S->pull.n; j++) fmax = pymax(fmax, ring_at(&S->pull, j)[2]);
    }
    set(S, t, C_pull_without_force, fmax <= s[S_pull_slack_N], dx, t - t0, fmax, 0);
}

/* ------------------------------------------------------------------ the shaping */
static void toward(Sup *S, double g1, double g2, double *o1, double *o2) {
    double d = S->s[S_a1_max] * S->s[S_T];
    *o1 = S->u_prev[0] + pymax(-d, pymin(d, g1 - S->u_prev[0]));
    d = S->s[S_a2_max] * S->s[S_T];
    *o2 = S->u_prev[1] + pymax(-d, pymin(d, g2 - S->u_prev[1]));
}

static void guard(Sup *S, double t, const double *in, double *w1, double *w2) {
    const double *s = S->s;
    double e = 2.0 * s[S_travel_margin], lag = s[S_T] + s[S_stop_lag];
    int g = 0;
    double w = *w1, x = in[I_dl], reach = x + w * lag + w * fabs(w) / (2.0 * s[S_a1_max]);
    if ((reach > s[S_dl_max] - e && w > 0) || (reach < s[S_dl_min] + e && w < 0)) g |= 1;
    w = *w2, x = in[I_du], reach = x + w * lag + w * fabs(w) / (2.0 * s[S_a2_max]);
    if ((reach > s[S_du_max] - e && w > 0) || (reach < s[S_du_min] + e && w < 0)) g |= 2;
    set(S, t, C_travel_guard, g != 0, (double)g, 0, 0, 0);
    double a, b;
    if (g & 1) {
        toward(S, 0.0, *w2, &a, &b);
        *w1 = a;
    }
    if (g & 2) {
        toward(S, *w1, 0.0, &a, &b);
        *w2 = b;
    }
}

static double rate_bound(Sup *S, double F, double F_lim, double gain, double a) {
    double room = F_lim - F;
    if (room <= 0.0) return 0.0;
    if (gain <= 0.0) return INFINITY;
    double b = S->s[S_stiffening];
    double d = b > 0 ? log1p(b * room / gain) / b : room / gain;
    double lag = S->s[S_T] + S->s[S_stop_lag];
    return pymax(0.0, a * (-lag + sqrt(lag * lag + 2.0 * d / a)));
}

static void filter(Sup *S, double t, const double *in, double u1, double u2, double *v1,
                   double *v2) {
    const double *s = S->s;
    double Fp = in[I_eFp], Fg = in[I_eFg];
    *v1 = u1;
    *v2 = u2;
    if (!(s[S_force_filter] != 0 && isfinite(Fp) && isfinite(Fg))) return;
    double kt = isfinite(in[I_ekt]) ? in[I_ekt] : 0.0;
    double k = pymax(pymax(s[S_kt], kt), S->k_obs);
    double G = (in[I_eFd] > 0.05 && Fg > 0) ? Fg / in[I_eFd] : 0.0;
    double a = pymin(s[S_a1_max], s[S_a2_max]);
    double Fp_now = Fp;
    if (S->pull.n >= 6) {
        double *p = ring_at(&S->pull, -6), t0 = p[0], f0 = p[2];
        if (t - t0 > 0) Fp_now += pymax(0.0, (Fp - f0) / (t - t0)) * s[S_stop_lag];
    }
    double n[2][2] = {{k, k}, {G * k, G * (k + s[S_ks])}};
    double F[2] = {Fp_now, Fg}, lim[2] = {s[S_Fp_max_N], s[S_Fg_max_N]};
    double lam = 1.0;
    for (int r = 0; r < 2; r++) {
        double norm = sqrt(n[r][0] * n[r][0] + n[r][1] * n[r][1]);
        if (norm > 0) {
            double rho = norm * rate_bound(S, F[r], (1 - s[S_filter_margin]) * lim[r], norm, a);
            double rate = n[r][0] * u1 + n[r][1] * u2;
            if (rate > rho) lam = pymin(lam, rho / rate);
        }
    }
    *v1 = lam * u1;
    *v2 = lam * u2;
    set(S, t, C_force_bound, lam < 1.0, u1, u2, *v1, *v2);
}

static void shape(Sup *S, double t, const double *in, double *g1, double *g2) {
    const double *s = S->s;
    double u1 = in[I_u1], u2 = in[I_u2];
    double scale = pymax(pymax(fabs(u1) / s[S_v1_max], fabs(u2) / s[S_v2_max]), 1.0);
    set(S, t, C_speed_scaled, scale > 1.0, u1, u2, scale, 0);
    double v1, v2, w1, w2;
    filter(S, t, in, u1 / scale, u2 / scale, &v1, &v2);
    int overrode = scale > 1.0 || v1 != u1 / scale || v2 != u2 / scale;
    toward(S, v1, v2, &w1, &w2);
    set(S, t, C_move_limited, fabs(w1 - v1) > 1e-9 || fabs(w2 - v2) > 1e-9, 0, 0, 0, 0);
    *g1 = w1;
    *g2 = w2;
    guard(S, t, in, g1, g2);
    S->overrode = overrode || *g1 != w1 || *g2 != w2;
}

/* Supervisor.step after Python's part: out = u1, u2, mode, limited, events, out of memory */
int traction_sup_step(Sup *S, const double *in, double *out) {
    const double *s = S->s;
    double t = in[I_t];
    S->t_admitted = t;
    check_inputs(S, t, in);
    check_forces(S, t, in);
    check_pull(S, t, in);
    int kind = (int)in[I_cmd_kind];
    if (kind == K_EXCEPTION) {
        S->exc_run += 1;
        set(S, t, C_controller_error, 1, 0, 0, 0, 0);
        set(S, t, C_controller_repeated_errors, S->exc_run >= s[S_latch_after], (double)S->exc_run,
            0, 0, 0);
    } else if (kind != K_NOT_ADMITTED) {
        S->exc_run = 0;
        set(S, t, C_controller_error, 0, 0, 0, 0, 0);
        set(S, t, C_controller_garbage, kind == K_GARBAGE, 0, 0, 0, 0);
    }
    set(S, t, C_controller_fallback, in[I_fallback] != 0, 0, 0, 0, 0);
    int over = in[I_compute] > s[S_deadline];
    S->overrun_run = over ? S->overrun_run + 1 : 0;
    set(S, t, C_deadline_overrun, over, in[I_compute], 0, 0, 0);
    set(S, t, C_deadline_overruns, S->overrun_run >= s[S_overrun_latch], (double)S->overrun_run,
        0, 0, 0);
    int mode = 0;
    for (int c = 0; c < NCOND; c++)
        if (S->active[c] && S->reaction[c] > mode) mode = S->reaction[c];
    S->mode = mode;
    double u1, u2;
    if (mode == 0 && kind == K_COMMAND) {
        shape(S, t, in, &u1, &u2);
        S->limited = S->overrode;
    } else {
        double w1, w2;
        if (mode == R_RELEASE)
            toward(S, 0.0, -pymin(s[S_release], s[S_v2_max]), &w1, &w2);
        else if (mode == R_BACKOFF)
            toward(S, -pymin(s[S_backoff], s[S_v1_max]), 0.0, &w1, &w2);
        else
            toward(S, 0.0, 0.0, &w1, &w2);
        guard(S, t, in, &w1, &w2);
        u1 = w1;
        u2 = w2;
        S->limited = 1;
    }
    S->u_prev[0] = u1;
    S->u_prev[1] = u2;
    if (!ring_push(&S->sent, t, u1, u2)) S->oom = 1;
    out[0] = u1;
    out[1] = u2;
    out[2] = mode;
    out[3] = S->limited;
    out[4] = S->nev;
    out[5] = S->oom;
    return S->nev;
}

/* the events since the last drain, REC doubles each; the buffer is emptied */
int traction_sup_events(Sup *S, double *buf) {
    int n = S->nev;
    memcpy(buf, S->ev, sizeof(double) * (size_t)REC * (size_t)n);
    S->nev = 0;
    return n;
}

/* state Python reads and sets: u_prev, letting_go, active and latched, mode */
void traction_sup_state(Sup *S, double *u_prev, int *active, int *latched, double *since) {
    u_prev[0] = S->u_prev[0];
    u_prev[1] = S->u_prev[1];
    for (int c = 0; c < NCOND; c++) {
        active[c] = S->active[c];
        latched[c] = S->latched[c];
        since[c] = S->since[c];
    }
}
void traction_sup_set_u_prev(Sup *S, double u1, double u2) {
    S->u_prev[0] = u1;
    S->u_prev[1] = u2;
}
