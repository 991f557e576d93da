/* The batch path's per-vehicle sample loop in C (issue 7 point 6): busenergy.engine.batch._ckernel.
 *
 * A statement-by-statement translation of ``_kernel.py`` (which stays the readable reference
 * and the pure-Python fallback); the indices below are the ``_kernel.py`` constants and
 * ``tests/engine/test_kernel.py`` checks that both sides agree on them. Why C and not numba
 * is argued in ``_kernel.py``'s docstring. Build: setup.py, with -ffp-contract=off (no fused
 * multiply-add: every operation rounds as CPython's float does) and no -ffast-math.
 *
 * The only entry point is ``run(fs, st, pf, pi, rt, same_start, cand, unknown, cur, hits,
 * dts, t, lat, lon, hdg, spd, odo, vb, ib, vd, idr, rcode, rows, i1, psi_tab, aux_at_tab,
 * time_tab, aux_tab, rec_t, rec_d, rec_ed, rec_ea, out, outi, out0)``, the arguments of
 * ``_kernel.run``: C-contiguous numpy arrays (float64, int64; the recorder float32), taken
 * through the buffer protocol (no numpy headers needed to build).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t i64;

#define J_PER_KWH 3.6e6
#define INV_J_PER_KWH (1.0 / 3.6e6)
#define MAX_DT_SCALE 600.0
#define RATE_WINDOW 64

enum { IDLE, ARMED, RUNNING, ARRIVING };
enum { EV_NONE, ARM, ANCHOR, DEPART, END_HERE, END_BEFORE, ABANDON, RESTART, DISARM };

#define CAN_OK (1 << 0)
#define PREPROCESS_OK (1 << 1)
#define ESTIMATION_ACTIVE (1 << 2)
#define DRIVE_OK (1 << 3)
#define AUX_OK (1 << 4)
#define TOTAL_OK (1 << 5)
#define RELIABILITY_OK (1 << 6)
#define OUTPUT_OK (1 << 8)
#define ERRORS_OK (DRIVE_OK | AUX_OK | TOTAL_OK)

#define FL_RESTARTED (1 << 0)
#define FL_LEFT_ROUTE (1 << 1)
#define FL_TOO_LONG (1 << 2)
#define FL_GAP_BRIDGED (1 << 3)
#define FL_GAP_TOO_LONG (1 << 4)

enum { RET_DONE, RET_START, RET_END, RET_GROW };
#define STATUS_COMPLETE 1
#define STATUS_ABANDONED 2

enum {
    S_STARTED, S_N_DT, S_REPAIRED, S_POWER_OK, S_DSTATE, S_ROUTE, S_STOP_HITS, S_LEFT_START,
    S_ABANDON_TOO_LONG, S_SCHED, S_UNKNOWN, S_TRIP, S_N, S_FLAGS, S_CHECKS, S_HAS_LOOKUP,
    S_LAST_I, S_AUX_LAST_I, S_PENDING, S_NEXT, S_OUT_N, S_REC_N, S_END_STATUS, S_NCAND,
    S_TRIPNO, S_EV_I, S_COUNTERS
};
#define N_COUNTERS 14
#define S_SIZE (S_COUNTERS + N_COUNTERS)
enum {
    C_ACCEPTED = S_COUNTERS, C_BAD_TIME, C_DUPLICATE, C_TIME_BACKWARDS, C_GPS_HELD,
    C_HEADING_HELD, C_SPEED_HELD, C_ODOMETER_BACKWARDS, C_ODOMETER_RESETS,
    C_DISTANCE_INTEGRATED, C_POWER_MISSING, C_DRIVE_POWER_MISSING, C_GAPS, C_HIGH_RATE
};

enum {
    F_TIME, F_LAT, F_LON, F_HDG, F_SPEED, F_DIST, F_EBAT, F_EDRV, F_EAUX, F_PBAT, F_PDRV,
    F_DT, F_GAP_S, F_GAP_D, F_ODO_OFF, F_T_POW, F_D_POW, F_GAP_BAT, F_GAP_DRV, F_TYP_DT,
    F_MOV_HDG, F_MAX_D, F_MAX_T, F_START_T, F_START_D, F_ANCHOR
};
#define F_PREV (F_ANCHOR + 5)
#define F_END (F_PREV + 5)
enum {
    F_T0 = F_END + 5, F_D0, F_EB0, F_ED0, F_NORM, F_MASS, F_MASS_P, F_GAIN, F_GAIN_P,
    F_LAST_PROJ, F_NEXT_REC_D, F_NEXT_REC_T, F_TIME_TOT, F_INV_STEP, F_PSI_TOT, F_AUX_TOT,
    F_INV_LEN, F_INV_AUX_STEP, F_BR_S, F_BR_J, F_MASS0, F_PSI_SEEN, F_STEP_M, F_AUX_STEP_S,
    F_AUX_MEAN_W, F_GAIN0, F_STAND_E_J, F_STAND_S, F_STAND_REF_KWH, F_PREV_EB_J,
    F_PREV_PSI_A_KWH, F_CHARGED_J, F_PREV_STAND, F_MASS_REF, F_PACE0
};
#define INT_POINTS 11
#define F_INT_LO (F_END + 40)
#define F_INT_HI (F_INT_LO + INT_POINTS)
#define F_INT_PTS (F_INT_HI + INT_POINTS)
#define F_INT_NEXT (F_INT_PTS + INT_POINTS)
#define F_SIZE (F_INT_NEXT + 1)

enum {
    P_GAP_LIMIT, P_GAP_FACTOR, P_FAST_DT, P_ODO_RESET, P_STAND, P_MOVE, P_INV_DT, P_REC_STEP,
    P_REC_EVERY, P_MASS_AFTER, P_MASS_HALF, P_BATTERY_HALF, P_AUX_HALF, P_LIMIT_PCT,
    P_LIMIT_FRAC, P_REL_LIMIT, P_MAX_GAP, P_DRIVE_P0, P_AUX_P0, P_D1, P_D2, P_D3, P_A1, P_A2,
    P_A3, P_REL_FLOOR, P_MASS_RAMP_FROM, P_MASS_RAMP_TO, P_AUX_RAMP_FROM, P_AUX_RAMP_TO,
    P_INT_Z, P_INT_LO
};
#define P_INT_HI (P_INT_LO + INT_POINTS)
#define PF_SIZE (P_INT_HI + INT_POINTS)
enum {
    PI_DRIVETRAIN, PI_INTERVAL_MEAN, PI_REMAINDER, PI_CHECK_AFTER, PI_EST_KIND,
    PI_D_NORMALISED, PI_A_NORMALISED, PI_BATTERY_SPLIT, PI_SIZE
};
enum { EST_KALMAN, EST_RLS, EST_GRADIENT };
enum {
    R_S_LAT, R_S_LON, R_S_HDG, R_S_LATR, R_S_LONR, R_S_HDGR, R_E_LAT, R_E_LON, R_E_HDG,
    R_E_LATR, R_E_LONR, R_E_HDGR, R_MASS, R_SIZE
};
#define N_OUT 19
enum { OI_CHECKS, OI_TRIPNO, OI_ROW };

/* Everything one call works on. */
typedef struct {
    double *fs;
    i64 *st;
    const double *pf;
    const i64 *pi;
    const double *rt; /* [nr][R_SIZE] */
    const i64 *same_start; /* [nr][nr] */
    const i64 *cand; /* [n_codes][nr] */
    const i64 *unknown;
    i64 *cur;
    i64 *hits;
    double *dts;
    i64 nr;
    const double *psi_tab, *aux_at_tab, *time_tab, *aux_tab;
    i64 n_psi, n_aux;
    float *rec_t, *rec_d, *rec_ed, *rec_ea;
    i64 cap;
    double *out; /* [N_OUT][n_out] */
    i64 *outi; /* [3][n_out] */
    i64 n_out;
    i64 n_out_base; /* out0: this vehicle's first output column */
} K;

#define RT(k, j, c) ((k)->rt[(j) * R_SIZE + (c)])

/* Python's float % for a positive divisor (numba's too): the sign of the divisor. */
static inline double py_mod(double x, double w)
{
    double m = fmod(x, w);
    if (m != 0.0) {
        if ((w < 0.0) != (m < 0.0)) m += w;
    } else {
        m = copysign(0.0, w);
    }
    return m;
}

static inline double hdiff(double a, double b)
{
    double d = py_mod(fabs(a - b), 360.0);
    return d > 180.0 ? 360.0 - d : d;
}

static inline int in_start_box(const K *k, i64 j, double lat, double lon)
{
    return fabs(lat - RT(k, j, R_S_LAT)) < RT(k, j, R_S_LATR)
        && fabs(lon - RT(k, j, R_S_LON)) < RT(k, j, R_S_LONR);
}

static inline int start_contains(const K *k, i64 j, double lat, double lon, double hdg)
{
    return fabs(lat - RT(k, j, R_S_LAT)) < RT(k, j, R_S_LATR)
        && fabs(lon - RT(k, j, R_S_LON)) < RT(k, j, R_S_LONR)
        && hdiff(hdg, RT(k, j, R_S_HDG)) < RT(k, j, R_S_HDGR);
}

static inline int stop_contains(const K *k, i64 j, double lat, double lon, double hdg)
{
    return fabs(lat - RT(k, j, R_E_LAT)) < RT(k, j, R_E_LATR)
        && fabs(lon - RT(k, j, R_E_LON)) < RT(k, j, R_E_LONR)
        && hdiff(hdg, RT(k, j, R_E_HDG)) < RT(k, j, R_E_HDGR);
}

/* The estimators' fast steppers: (theta, p) -> (*theta_out, *p_out). */
static void estimator_step(i64 kind, double a1, double a2, double a3, int normalised,
                           double theta, double p, double psi, double y, double dt_scale,
                           double *theta_out, double *p_out)
{
    if (kind == EST_KALMAN) {
        double r1 = a1, r2 = a2;
        double denom = r2 + psi * p * psi;
        double k = (p / denom) * psi;
        *theta_out = theta + k * (y - psi * theta);
        *p_out = p * (r2 / denom) + r1 * dt_scale;
        return;
    }
    if (kind == EST_RLS) {
        double lam1 = a1, p_min = a2, p_max = a3;
        double lam = dt_scale == 1.0 ? lam1 : pow(lam1, dt_scale);
        double q = p / (lam + psi * p * psi);
        *theta_out = theta + (q * psi) * (y - psi * theta);
        *p_out = q > p_max ? p_max : (q < p_min ? p_min : q);
        return;
    }
    double gamma = a1, bias = a2, k;
    if (normalised)
        k = gamma / (psi * psi + bias) * dt_scale * psi;
    else
        k = gamma * dt_scale * psi;
    *theta_out = theta + k * (y - psi * theta);
    *p_out = p;
}

static inline double reliability(double a_rel)
{
    return !(a_rel <= 20.0) ? 0.0 : (a_rel < 1.0 ? 100.0 : 100.0 - 5.0 * a_rel);
}

static i64 check_bits(i64 base, double projected, double est, double meas, double m, double n,
                      int power_ok, i64 n_s, double dt, double typ, int repaired,
                      i64 check_after, double a, double limit_pct, double lim,
                      double est_drive, double y_drive, double est_aux, double y_aux,
                      double rel, double rel_limit)
{
    i64 mask = base;
    if (isfinite(projected) && isfinite(est) && isfinite(meas) && isfinite(m) && isfinite(n))
        mask |= OUTPUT_OK;
    if (power_ok && (n_s == 1 || !(dt <= 0.5 * typ || dt >= 2.0 * typ))) mask |= CAN_OK;
    if (!repaired) mask |= PREPROCESS_OK;
    if (n_s <= check_after) {
        mask |= ERRORS_OK;
    } else {
        if (a <= limit_pct) mask |= TOTAL_OK;
        double b = lim * fabs(y_drive);
        if (!(fabs(est_drive - y_drive) > b && b > 1e-6 * lim)) mask |= DRIVE_OK;
        b = lim * fabs(y_aux);
        if (!(fabs(est_aux - y_aux) > b && b > 1e-6 * lim)) mask |= AUX_OK;
    }
    if (rel > rel_limit) mask |= RELIABILITY_OK;
    return mask;
}

/* int(x) for a table index: truncation toward zero as Python's; NaN and values beyond
 * int64 (an infinite distance from a broken odometer) give INT64_MAX, so the caller takes
 * its "past the table's end" branch instead of C's undefined conversion. */
static inline i64 trunc_index(double x)
{
    if (x < 9.0e18) return x > -9.0e18 ? (i64)x : 0;
    return INT64_MAX;
}

static inline double table_at(const double *table, i64 len, double x)
{
    if (x <= 0.0) return table[0];
    i64 i = trunc_index(x);
    i64 last = len - 1;
    if (i >= last) return table[last];
    return table[i] + (x - (double)i) * (table[i + 1] - table[i]);
}

static inline double aux_energy(const K *k, double elapsed_s)
{
    const double *fs = k->fs;
    double x = elapsed_s / fs[F_AUX_STEP_S];
    if (x <= 0.0) return 0.0;
    i64 i = trunc_index(x);
    i64 last = k->n_aux - 1;
    if (i >= last) {
        double extra_s = elapsed_s - (double)last * fs[F_AUX_STEP_S];
        return k->aux_tab[last] + fs[F_AUX_MEAN_W] * extra_s / 3.6e6;
    }
    double f = x - (double)i;
    return k->aux_tab[i] + f * (k->aux_tab[i + 1] - k->aux_tab[i]);
}

/* ------------------------------------------------------------------------- cleaner */
static int push(K *k, double t, double lat, double lon, double hdg, double spd, double odo,
                double vb, double ib, double vd, double idr)
{
    double *fs = k->fs;
    i64 *st = k->st;
    const double *pf = k->pf;
    double last_t = fs[F_TIME];
    double dt;
    if (t - t != 0.0) {
        st[C_BAD_TIME] += 1;
        return 0;
    }
    if (st[S_STARTED]) {
        if (t == last_t) {
            st[C_DUPLICATE] += 1;
            return 0;
        }
        if (t < last_t) {
            st[C_TIME_BACKWARDS] += 1;
            return 0;
        }
        dt = t - last_t;
    } else {
        dt = 0.0;
        st[S_STARTED] = 1;
    }
    st[C_ACCEPTED] += 1;
    int repaired = 0;
    if (dt > 0.0) {
        if (dt < pf[P_FAST_DT]) st[C_HIGH_RATE] += 1;
        i64 n_dt = st[S_N_DT];
        k->dts[n_dt % RATE_WINDOW] = dt;
        n_dt += 1;
        st[S_N_DT] = n_dt;
        if (n_dt % RATE_WINDOW == 0
            || (n_dt < RATE_WINDOW && (n_dt & (n_dt - 1)) == 0 && n_dt >= 4)) {
            i64 n = n_dt < RATE_WINDOW ? n_dt : RATE_WINDOW;
            double window[RATE_WINDOW];
            memcpy(window, k->dts, (size_t)n * sizeof(double));
            for (i64 a = 1; a < n; a++) { /* insertion sort: the values, as np.sort */
                double v = window[a];
                i64 b = a - 1;
                while (b >= 0 && window[b] > v) {
                    window[b + 1] = window[b];
                    b--;
                }
                window[b + 1] = v;
            }
            i64 half = n / 2;
            fs[F_TYP_DT] = (n % 2) ? window[half] : 0.5 * (window[half - 1] + window[half]);
        }
    }
    fs[F_DT] = dt;
    fs[F_TIME] = t;
    if (lat - lat == 0.0 && lon - lon == 0.0) { /* finite: NaN and inf are held */
        fs[F_LAT] = lat;
        fs[F_LON] = lon;
    } else {
        st[C_GPS_HELD] += 1;
        repaired = 1;
    }
    if (hdg - hdg == 0.0) {
        fs[F_HDG] = py_mod(hdg, 360.0);
    } else {
        st[C_HEADING_HELD] += 1;
        repaired = 1;
    }
    double prev_speed = fs[F_SPEED];
    double speed;
    if (spd - spd == 0.0 && spd > -1e3) {
        speed = spd > 0.0 ? spd : 0.0;
        fs[F_SPEED] = speed;
    } else {
        st[C_SPEED_HELD] += 1;
        speed = prev_speed;
        repaired = 1;
    }
    double d = fs[F_DIST];
    double d_new;
    if (odo - odo == 0.0) {
        if (fs[F_ODO_OFF] != fs[F_ODO_OFF]) fs[F_ODO_OFF] = odo - d;
        d_new = odo - fs[F_ODO_OFF];
        if (d_new < d - pf[P_ODO_RESET]) {
            st[C_ODOMETER_RESETS] += 1;
            fs[F_ODO_OFF] = odo - d;
            d_new = d;
        } else if (d_new < d) {
            st[C_ODOMETER_BACKWARDS] += 1;
            repaired = 1;
            d_new = d;
        }
    } else {
        st[C_DISTANCE_INTEGRATED] += 1;
        d_new = d + 0.5 * (prev_speed + speed) * dt;
    }
    fs[F_DIST] = d_new;
    double p_bat = vb * ib;
    fs[F_GAP_S] = 0.0;
    int drivetrain = k->pi[PI_DRIVETRAIN] != 0;
    int interval_mean = k->pi[PI_INTERVAL_MEAN] != 0;
    if (p_bat - p_bat == 0.0) {
        double p_drv;
        if (drivetrain) {
            p_drv = vd * idr;
            if (p_drv - p_drv != 0.0) {
                st[C_DRIVE_POWER_MISSING] += 1;
                repaired = 1;
                p_drv = fs[F_PDRV] == fs[F_PDRV] ? fs[F_PDRV] : 0.0;
            }
        } else {
            p_drv = NAN;
        }
        double t_prev = fs[F_T_POW];
        st[S_POWER_OK] = 1;
        if (t_prev == t_prev) {
            double span = t - t_prev;
            if (span > pf[P_GAP_LIMIT] && span > pf[P_GAP_FACTOR] * fs[F_TYP_DT]) {
                st[C_GAPS] += 1;
                fs[F_GAP_S] = span;
                fs[F_GAP_D] = d_new - fs[F_D_POW];
            }
            double e_bat = interval_mean ? span * p_bat : 0.5 * span * (fs[F_PBAT] + p_bat);
            fs[F_EBAT] += e_bat;
            fs[F_GAP_BAT] = e_bat;
            if (drivetrain) {
                double e_drv =
                    interval_mean ? span * p_drv : 0.5 * span * (fs[F_PDRV] + p_drv);
                fs[F_EDRV] += e_drv;
                fs[F_EAUX] += e_bat - e_drv;
                fs[F_GAP_DRV] = e_drv;
            }
        }
        fs[F_PBAT] = p_bat;
        fs[F_PDRV] = p_drv;
        fs[F_T_POW] = t;
        fs[F_D_POW] = d_new;
    } else {
        st[C_POWER_MISSING] += 1;
        repaired = 1;
        st[S_POWER_OK] = 0;
    }
    st[S_REPAIRED] = repaired ? 1 : 0;
    return 1;
}

/* ------------------------------------------------------------------------ detector */
static void reset(K *k)
{
    k->st[S_DSTATE] = IDLE;
    k->st[S_ROUTE] = -1;
    k->st[S_STOP_HITS] = 0;
    k->fs[F_MAX_D] = INFINITY;
    k->fs[F_MAX_T] = INFINITY;
}

static int depart(K *k)
{
    k->st[S_DSTATE] = RUNNING;
    k->st[S_STOP_HITS] = 0;
    k->st[S_LEFT_START] = 0;
    return DEPART;
}

static void clear_hits(K *k)
{
    for (i64 j = 0; j < k->nr; j++) k->hits[j] = 0;
}

static int other_start(K *k, i64 route, double lat, double lon, double hdg)
{
    int found = 0;
    for (i64 j = 0; j < k->nr; j++) {
        if (!k->cur[j]) continue;
        if (j == route || k->same_start[j * k->nr + route]) continue;
        if (start_contains(k, j, lat, lon, hdg)) {
            k->hits[j] += 1;
            if (k->hits[j] >= 2) found = 1;
        } else {
            k->hits[j] = 0;
        }
    }
    if (found) clear_hits(k);
    return found;
}

static int detect(K *k)
{
    double *fs = k->fs;
    i64 *st = k->st;
    const double *pf = k->pf;
    double lat = fs[F_LAT], lon = fs[F_LON], hdg = fs[F_HDG], speed = fs[F_SPEED];
    i64 state = st[S_DSTATE];
    int standing = !(speed > pf[P_STAND]);
    if (!standing) fs[F_MOV_HDG] = hdg;
    if (state == IDLE) {
        for (i64 j = 0; j < k->nr; j++) {
            if (!k->cur[j]) continue;
            if (in_start_box(k, j, lat, lon)
                && (standing || hdiff(hdg, RT(k, j, R_S_HDG)) < RT(k, j, R_S_HDGR))) {
                k->hits[j] += 1;
                if (k->hits[j] >= 2) {
                    st[S_DSTATE] = ARMED;
                    st[S_ROUTE] = j;
                    clear_hits(k);
                    if (speed > pf[P_MOVE]) return depart(k);
                    return ARM;
                }
            } else {
                k->hits[j] = 0;
            }
        }
        return EV_NONE;
    }
    i64 route = st[S_ROUTE];
    if (route < 0) {
        reset(k);
        return EV_NONE;
    }
    if (state == ARMED) {
        int inside = in_start_box(k, route, lat, lon);
        if (standing) return inside ? ANCHOR : EV_NONE;
        if (speed > pf[P_MOVE] || !inside) {
            if (hdiff(hdg, RT(k, route, R_S_HDG)) < RT(k, route, R_S_HDGR)) return depart(k);
            for (i64 j = 0; j < k->nr; j++) {
                if (k->cur[j] && j != route && start_contains(k, j, lat, lon, hdg)) {
                    st[S_ROUTE] = j;
                    return depart(k);
                }
            }
            reset(k);
            return DISARM;
        }
        return EV_NONE;
    }
    if (standing) hdg = fs[F_MOV_HDG];
    if (fs[F_DIST] - fs[F_START_D] > fs[F_MAX_D] || fs[F_TIME] - fs[F_START_T] > fs[F_MAX_T]) {
        reset(k);
        st[S_ABANDON_TOO_LONG] = 1;
        return ABANDON;
    }
    if (state == RUNNING) {
        double slat = RT(k, route, R_E_LAT), slon = RT(k, route, R_E_LON);
        double slr = RT(k, route, R_E_LATR), slo = RT(k, route, R_E_LONR);
        double dla = lat - slat, dlo = lon - slon;
        if (-slr < dla && dla < slr && -slo < dlo && dlo < slo
            && stop_contains(k, route, lat, lon, hdg)) {
            st[S_STOP_HITS] += 1;
            if (st[S_STOP_HITS] >= 2) {
                st[S_DSTATE] = ARRIVING;
                if (speed <= pf[P_STAND]) {
                    reset(k);
                    return END_HERE;
                }
            }
        } else {
            st[S_STOP_HITS] = 0;
            if (st[S_NCAND] > 1 && other_start(k, route, lat, lon, hdg)) {
                reset(k);
                st[S_ABANDON_TOO_LONG] = 0;
                return ABANDON;
            }
            if (!st[S_LEFT_START]) {
                if (!in_start_box(k, route, lat, lon))
                    st[S_LEFT_START] = 1;
                else if (standing)
                    return RESTART;
            }
        }
        return EV_NONE;
    }
    int inside = fabs(lat - RT(k, route, R_E_LAT)) < RT(k, route, R_E_LATR)
        && fabs(lon - RT(k, route, R_E_LON)) < RT(k, route, R_E_LONR);
    if (!inside) {
        reset(k);
        return END_BEFORE;
    }
    if (speed <= pf[P_STAND]) {
        reset(k);
        return END_HERE;
    }
    return EV_NONE;
}

/* -------------------------------------------------------------------------- engine */
static void snapshot(double *fs, int at)
{
    fs[at] = fs[F_TIME];
    fs[at + 1] = fs[F_DIST];
    fs[at + 2] = fs[F_EBAT];
    fs[at + 3] = fs[F_EDRV];
    fs[at + 4] = fs[F_EAUX];
}

static void reanchor(K *k, int at)
{
    double *fs = k->fs;
    i64 *st = k->st;
    const double *pf = k->pf;
    fs[F_START_T] = fs[at];
    fs[F_START_D] = fs[at + 1];
    fs[F_T0] = fs[at];
    fs[F_D0] = fs[at + 1];
    fs[F_EB0] = fs[at + 2];
    fs[F_ED0] = fs[at + 3];
    fs[F_MASS] = fs[F_MASS0];
    fs[F_MASS_P] = pf[P_DRIVE_P0];
    fs[F_PSI_SEEN] = 0.0;
    fs[F_STAND_E_J] = 0.0;
    fs[F_STAND_S] = 0.0;
    fs[F_STAND_REF_KWH] = 0.0;
    fs[F_PREV_EB_J] = 0.0;
    fs[F_PREV_PSI_A_KWH] = 0.0;
    fs[F_CHARGED_J] = 0.0;
    fs[F_PREV_STAND] = 0.0;
    fs[F_GAIN] = fs[F_GAIN0];
    fs[F_GAIN_P] = pf[P_AUX_P0];
    st[S_N] = 0;
    fs[F_BR_S] = 0.0;
    fs[F_BR_J] = 0.0;
    k->rec_t[0] = 0.0f;
    k->rec_d[0] = 0.0f;
    k->rec_ed[0] = 0.0f;
    k->rec_ea[0] = 0.0f;
    st[S_REC_N] = 1;
    fs[F_NEXT_REC_D] = 0.0;
    fs[F_NEXT_REC_T] = 0.0;
}

static void end_trip(K *k, int at, i64 status)
{
    for (int j = 0; j < 5; j++) k->fs[F_END + j] = k->fs[at + j];
    k->st[S_END_STATUS] = status;
    k->st[S_TRIP] = 0;
}

static int bridge_gap(K *k)
{
    double *fs = k->fs;
    i64 *st = k->st;
    st[S_FLAGS] |= FL_GAP_BRIDGED;
    double gap_s = fs[F_GAP_S];
    if (gap_s > k->pf[P_MAX_GAP]) {
        st[S_FLAGS] |= FL_GAP_TOO_LONG;
        reset(k);
        end_trip(k, F_PREV, STATUS_ABANDONED);
        return 1;
    }
    fs[F_BR_S] += gap_s;
    if (!st[S_HAS_LOOKUP]) {
        fs[F_BR_J] += fabs(fs[F_GAP_BAT]);
        return 0;
    }
    double d_now = fs[F_DIST] - fs[F_D0];
    double d_before = d_now - fs[F_GAP_D];
    double step = fs[F_STEP_M];
    double drive_j = (fs[F_MASS]
                      * (table_at(k->psi_tab, k->n_psi, d_now / step)
                         - table_at(k->psi_tab, k->n_psi, d_before / step)))
        * J_PER_KWH;
    double el_now = fs[F_TIME] - fs[F_T0];
    double aux_j = (fs[F_GAIN] * (aux_energy(k, el_now) - aux_energy(k, el_now - gap_s)))
        * J_PER_KWH;
    double gap_bat = fs[F_GAP_BAT];
    double gap_drv = fs[F_GAP_DRV];
    fs[F_EBAT] += (drive_j + aux_j) - gap_bat;
    if (k->pi[PI_DRIVETRAIN]) {
        fs[F_EDRV] += drive_j - gap_drv;
        fs[F_EAUX] += aux_j - (gap_bat - gap_drv);
    }
    fs[F_GAP_BAT] = drive_j + aux_j;
    fs[F_GAP_DRV] = drive_j;
    fs[F_BR_J] += fabs(fs[F_GAP_BAT]);
    return 0;
}

static void estimate(K *k, i64 row)
{
    double *fs = k->fs;
    i64 *st = k->st;
    const double *pf = k->pf;
    const i64 *pi = k->pi;
    double d = fs[F_DIST] - fs[F_D0];
    double el = fs[F_TIME] - fs[F_T0];
    double eb = fs[F_EBAT] - fs[F_EB0];
    i64 n_s = st[S_N] + 1;
    st[S_N] = n_s;
    int drivetrain = pi[PI_DRIVETRAIN] != 0;
    double deb = eb - fs[F_PREV_EB_J];
    fs[F_PREV_EB_J] = eb;
    int standing = fs[F_SPEED] <= pf[P_STAND] && !(fs[F_GAP_S] > 0.0);
    if (standing && deb < 0.0 && fs[F_PREV_STAND] > 0.0) fs[F_CHARGED_J] -= deb;
    fs[F_PREV_STAND] = standing ? 1.0 : 0.0;
    double ed, ea;
    if (drivetrain) {
        ed = fs[F_EDRV] - fs[F_ED0];
        ea = eb - ed;
    } else if (pi[PI_BATTERY_SPLIT]) {
        if (standing) {
            fs[F_STAND_E_J] += deb;
            fs[F_STAND_S] += fs[F_DT];
        }
        double stand_s = fs[F_STAND_S];
        ea = 0.0;
        if (stand_s > 0.0) {
            double moving = el - stand_s;
            if (moving < 0.0) moving = 0.0;
            ea = fs[F_STAND_E_J] + fs[F_STAND_E_J] / stand_s * moving;
        }
        double last_ea = (double)k->rec_ea[st[S_REC_N] - 1];
        if (!(ea > last_ea)) ea = last_ea;
        ed = eb - ea;
    } else {
        ed = eb;
        ea = 0.0;
    }
    if (d >= fs[F_NEXT_REC_D] || el >= fs[F_NEXT_REC_T]) {
        i64 r = st[S_REC_N];
        k->rec_t[r] = (float)el;
        k->rec_d[r] = (float)d;
        k->rec_ed[r] = (float)ed;
        k->rec_ea[r] = (float)ea;
        st[S_REC_N] = r + 1;
        fs[F_NEXT_REC_D] = d + pf[P_REC_STEP];
        fs[F_NEXT_REC_T] = el + pf[P_REC_EVERY];
    }
    if (!st[S_HAS_LOOKUP]) return;
    double meas = eb * INV_J_PER_KWH;
    double x = d * fs[F_INV_STEP];
    double psi_d, aux_ref_d, t_ref_d, p0, f;
    i64 i;
    if (x <= 0.0) {
        psi_d = 0.0;
        aux_ref_d = 0.0;
        t_ref_d = 0.0;
    } else {
        i = trunc_index(x);
        if (i >= st[S_LAST_I]) {
            psi_d = fs[F_PSI_TOT];
            aux_ref_d = fs[F_AUX_TOT];
            t_ref_d = fs[F_TIME_TOT];
        } else {
            f = x - (double)i;
            p0 = k->psi_tab[i];
            psi_d = p0 + f * (k->psi_tab[i + 1] - p0);
            p0 = k->aux_at_tab[i];
            aux_ref_d = p0 + f * (k->aux_at_tab[i + 1] - p0);
            p0 = k->time_tab[i];
            t_ref_d = p0 + f * (k->time_tab[i + 1] - p0);
        }
    }
    x = el * fs[F_INV_AUX_STEP];
    i = trunc_index(x);
    double psi_a;
    if (i >= st[S_AUX_LAST_I]) {
        psi_a = aux_energy(k, el);
    } else {
        p0 = k->aux_tab[i];
        psi_a = p0 + (x - (double)i) * (k->aux_tab[i + 1] - p0);
    }
    double y_drive, y_aux;
    if (drivetrain) {
        y_drive = ed * INV_J_PER_KWH;
        y_aux = ea * INV_J_PER_KWH;
    } else if (pi[PI_BATTERY_SPLIT] && fs[F_AUX_TOT] > 0.0) {
        if (standing) fs[F_STAND_REF_KWH] += psi_a - fs[F_PREV_PSI_A_KWH];
        fs[F_PREV_PSI_A_KWH] = psi_a;
        y_aux = ea * INV_J_PER_KWH;
        y_drive = meas - y_aux;
    } else {
        y_aux = psi_a;
        y_drive = meas - psi_a;
    }
    double dt = fs[F_DT];
    double scale = dt * pf[P_INV_DT];
    if (scale > MAX_DT_SCALE)
        scale = MAX_DT_SCALE;
    else if (scale <= 0.0)
        scale = 1.0;
    i64 kind = pi[PI_EST_KIND];
    double m = fs[F_MASS];
    double th, pp;
    if (d >= pf[P_MASS_AFTER] && (drivetrain || psi_d > fs[F_PSI_SEEN])) {
        estimator_step(kind, pf[P_D1], pf[P_D2], pf[P_D3], pi[PI_D_NORMALISED] != 0, m,
                       fs[F_MASS_P], psi_d, y_drive, scale, &th, &pp);
        m = th;
        fs[F_MASS_P] = pp;
        fs[F_MASS] = m;
        if (psi_d > fs[F_PSI_SEEN]) fs[F_PSI_SEEN] = psi_d;
    }
    double n = fs[F_GAIN];
    if (drivetrain) {
        if (psi_a > 0.0) {
            estimator_step(kind, pf[P_A1], pf[P_A2], pf[P_A3], pi[PI_A_NORMALISED] != 0, n,
                           fs[F_GAIN_P], psi_a, y_aux, scale, &th, &pp);
            n = th;
            fs[F_GAIN_P] = pp;
            fs[F_GAIN] = n;
        }
    } else if (standing && fs[F_STAND_REF_KWH] > 0.0) {
        estimator_step(kind, pf[P_A1], pf[P_A2], pf[P_A3], pi[PI_A_NORMALISED] != 0, n,
                       fs[F_GAIN_P], fs[F_STAND_REF_KWH], fs[F_STAND_E_J] * INV_J_PER_KWH,
                       scale, &th, &pp);
        n = th;
        fs[F_GAIN_P] = pp;
        fs[F_GAIN] = n;
    }
    double est_drive = m * psi_d;
    double est_aux = n * psi_a;
    double est = est_drive + est_aux;
    double aux_tot = fs[F_AUX_TOT];
    double psi_tot = fs[F_PSI_TOT];
    double source_kwh = m * psi_tot + n * aux_tot;
    double progress = d * fs[F_INV_LEN];
    p0 = fs[F_PACE0];
    double pace = t_ref_d > 60.0 ? el / t_ref_d : p0;
    if (pace > 2.0)
        pace = 2.0;
    else if (pace < 0.5)
        pace = 0.5;
    if (progress < 1.0) pace = p0 + (pace - p0) * progress;
    double m_rem = m;
    double h = drivetrain ? pf[P_MASS_HALF] : pf[P_BATTERY_HALF];
    double ramp_to = drivetrain ? pf[P_MASS_RAMP_TO] : 0.0;
    double share, w, a;
    if (psi_tot > 0.0 && (h > 0.0 || ramp_to > 0.0)) {
        share = fs[F_PSI_SEEN] / psi_tot;
        w = 1.0;
        if (h > 0.0) {
            x = share * share;
            w = x / (x + h * h);
        }
        if (ramp_to > 0.0 && share < ramp_to) {
            a = pf[P_MASS_RAMP_FROM];
            w = share <= a ? 0.0 : w * (share - a) / (ramp_to - a);
        }
        double m0 = fs[F_MASS0];
        m_rem = m0 + w * (m - m0);
    }
    double n_rem = n;
    h = drivetrain ? pf[P_AUX_HALF] : pf[P_BATTERY_HALF];
    ramp_to = drivetrain ? pf[P_AUX_RAMP_TO] : 0.0;
    if (aux_tot > 0.0 && (h > 0.0 || ramp_to > 0.0)) {
        share = (drivetrain ? psi_a : fs[F_STAND_REF_KWH]) / aux_tot;
        w = 1.0;
        if (h > 0.0) {
            x = share * share;
            w = x / (x + h * h);
        }
        if (ramp_to > 0.0 && share < ramp_to) {
            a = pf[P_AUX_RAMP_FROM];
            w = share <= a ? 0.0 : w * (share - a) / (ramp_to - a);
        }
        double n0 = fs[F_GAIN0];
        n_rem = n0 + w * (n - n0);
    }
    double remainder_kwh =
        meas + m_rem * (psi_tot - psi_d) + n_rem * pace * (aux_tot - aux_ref_d);
    double projected = pi[PI_REMAINDER] ? remainder_kwh : source_kwh;
    fs[F_LAST_PROJ] = projected;
    const i64 last = INT_POINTS - 1;
    x = progress * (double)last;
    double q_lo, q_hi;
    if (!(x > 0.0)) {
        q_lo = fs[F_INT_LO];
        q_hi = fs[F_INT_HI];
    } else {
        i = trunc_index(x);
        if (i >= last) {
            q_lo = fs[F_INT_LO + last];
            q_hi = fs[F_INT_HI + last];
        } else {
            f = x - (double)i;
            p0 = fs[F_INT_LO + i];
            q_lo = p0 + f * (fs[F_INT_LO + i + 1] - p0);
            p0 = fs[F_INT_HI + i];
            q_hi = p0 + f * (fs[F_INT_HI + i + 1] - p0);
        }
    }
    i64 kk = (i64)fs[F_INT_NEXT];
    if (kk <= last && x >= (double)kk) {
        while (kk <= last && x >= (double)kk) {
            fs[F_INT_PTS + kk] = projected;
            kk += 1;
        }
        fs[F_INT_NEXT] = (double)kk;
    }
    double widen = 0.0;
    double z = pf[P_INT_Z];
    if (z > 0.0) {
        double rest_d = psi_tot - psi_d;
        double rest_a = drivetrain ? pace * (aux_tot - aux_ref_d) : 0.0;
        double var = rest_d * rest_d * fs[F_MASS_P]
            + rest_a * rest_a * (drivetrain ? fs[F_GAIN_P] : 0.0);
        widen = var > 0.0 ? z * sqrt(var) : 0.0;
    }
    double nrm = fs[F_NORM];
    double kwh_per_pct = 0.01 * (nrm >= 0.0 ? nrm : -nrm);
    double low_kwh = projected + kwh_per_pct * q_lo - widen;
    double high_kwh = projected + kwh_per_pct * q_hi + widen;
    double err = meas > 1e-6 ? (est - meas) / meas * 100.0 : 0.0;
    a = err >= 0.0 ? err : -err;
    double bridged_j = fs[F_BR_J];
    double normative = fs[F_NORM];
    double den = meas >= 0.0 ? meas : -meas;
    double floor_kwh = pf[P_REL_FLOOR] * (normative >= 0.0 ? normative : -normative);
    if (den < floor_kwh) den = floor_kwh;
    double a_rel = den > 1e-6 ? (fabs(est - meas) + bridged_j * INV_J_PER_KWH) / den * 100.0
                              : 0.0;
    double rel = reliability(a_rel);
    i64 mask = check_bits(st[S_CHECKS], projected, est, meas, m, n, st[S_POWER_OK] != 0, n_s,
                          dt, fs[F_TYP_DT], st[S_REPAIRED] != 0, pi[PI_CHECK_AFTER], a,
                          pf[P_LIMIT_PCT], pf[P_LIMIT_FRAC], est_drive, y_drive, est_aux,
                          y_aux, rel, pf[P_REL_LIMIT]);
    i64 j = k->n_out_base + st[S_OUT_N];
    st[S_OUT_N] += 1;
    double *o = k->out;
    i64 no = k->n_out;
    o[0 * no + j] = fs[F_TIME];
    o[1 * no + j] = d;
    o[2 * no + j] = progress;
    o[3 * no + j] = normative;
    o[4 * no + j] = projected;
    o[5 * no + j] = meas;
    o[6 * no + j] = est;
    o[7 * no + j] = rel;
    o[8 * no + j] = m;
    o[9 * no + j] = n;
    o[10 * no + j] = err;
    o[11 * no + j] = (projected - normative) / normative * 100.0;
    o[12 * no + j] = remainder_kwh;
    o[13 * no + j] = source_kwh;
    o[14 * no + j] = y_drive;
    o[15 * no + j] = y_aux;
    o[16 * no + j] = bridged_j * INV_J_PER_KWH;
    o[17 * no + j] = low_kwh;
    o[18 * no + j] = high_kwh;
    k->outi[OI_CHECKS * no + j] = mask;
    k->outi[OI_TRIPNO * no + j] = st[S_TRIPNO];
    k->outi[OI_ROW * no + j] = row;
}

static void schedule(K *k, i64 code)
{
    i64 *st = k->st;
    st[S_SCHED] = code;
    if (k->unknown[code]) st[S_UNKNOWN] += 1;
    if (st[S_DSTATE] == IDLE) {
        i64 n = 0;
        for (i64 j = 0; j < k->nr; j++) {
            k->cur[j] = k->cand[code * k->nr + j];
            n += k->cur[j];
        }
        st[S_NCAND] = n;
        clear_hits(k);
    }
}

static void clear_anchor(double *fs)
{
    for (int j = 0; j < 5; j++) fs[F_ANCHOR + j] = NAN;
}

static int run_loop(K *k, const double *t, const double *lat, const double *lon,
                    const double *hdg, const double *spd, const double *odo, const double *vb,
                    const double *ib, const double *vd, const double *idr, const i64 *rcode,
                    const i64 *rows, i64 i1)
{
    double *fs = k->fs;
    i64 *st = k->st;
    i64 i = st[S_NEXT];
    if (st[S_PENDING]) {
        st[S_PENDING] = 0;
        reanchor(k, F_ANCHOR);
        clear_anchor(fs);
        fs[F_LAST_PROJ] = NAN;
        st[S_TRIP] = 1;
        estimate(k, rows[i]);
        i += 1;
    }
    while (i < i1) {
        if (st[S_REC_N] + 3 > k->cap) {
            st[S_NEXT] = i;
            return RET_GROW;
        }
        if (!push(k, t[i], lat[i], lon[i], hdg[i], spd[i], odo[i], vb[i], ib[i], vd[i], idr[i])) {
            i += 1;
            continue;
        }
        i64 code = rcode[i];
        if (code != st[S_SCHED]) schedule(k, code);
        if (st[S_TRIP] && fs[F_GAP_S] > 0.0) {
            if (bridge_gap(k)) {
                st[S_EV_I] = i;
                st[S_NEXT] = i + 1;
                return RET_END;
            }
        }
        int event = detect(k);
        if (event != EV_NONE) {
            if (event == ARM || event == ANCHOR) {
                snapshot(fs, F_ANCHOR);
            } else if (event == DISARM) {
                clear_anchor(fs);
            } else if (event == DEPART) {
                if (st[S_DSTATE] != IDLE && isnan(fs[F_ANCHOR])) snapshot(fs, F_ANCHOR);
                st[S_PENDING] = 1;
                st[S_EV_I] = i;
                st[S_NEXT] = i;
                return RET_START;
            } else if (event == RESTART) {
                if (st[S_TRIP]) {
                    snapshot(fs, F_END);
                    reanchor(k, F_END);
                    st[S_FLAGS] |= FL_RESTARTED;
                }
            } else if (event == END_HERE || event == END_BEFORE || event == ABANDON) {
                if (st[S_TRIP]) {
                    if (event == END_HERE) {
                        snapshot(fs, F_END);
                        end_trip(k, F_END, STATUS_COMPLETE);
                    } else if (event == END_BEFORE) {
                        end_trip(k, F_PREV, STATUS_COMPLETE);
                    } else {
                        st[S_FLAGS] |= FL_LEFT_ROUTE;
                        if (st[S_ABANDON_TOO_LONG]) st[S_FLAGS] |= FL_TOO_LONG;
                        snapshot(fs, F_END);
                        end_trip(k, F_END, STATUS_ABANDONED);
                    }
                    snapshot(fs, F_PREV);
                    st[S_EV_I] = i;
                    st[S_NEXT] = i + 1;
                    return RET_END;
                }
            }
            snapshot(fs, F_PREV);
            i += 1;
            continue;
        }
        if (!st[S_TRIP]) {
            i += 1;
            continue;
        }
        if (st[S_DSTATE] == ARRIVING) snapshot(fs, F_PREV);
        estimate(k, rows[i]);
        i += 1;
    }
    st[S_NEXT] = i;
    return RET_DONE;
}

/* ------------------------------------------------------------------ Python binding */
#define N_ARGS 35
#define N_ARRAYS 34 /* every argument but i1 (23) and out0 (34) is an array */

/* per argument: the element ('d' float64, 'q' int64, 'f' float32), writable, dims */
static const struct {
    const char *name;
    char kind;
    int writable;
    int ndim;
} ARGS[N_ARGS] = {
    {"fs", 'd', 1, 1},         {"st", 'q', 1, 1},         {"pf", 'd', 0, 1},
    {"pi", 'q', 0, 1},         {"rt", 'd', 0, 2},         {"same_start", 'q', 0, 2},
    {"cand", 'q', 0, 2},       {"unknown", 'q', 0, 1},    {"cur", 'q', 1, 1},
    {"hits", 'q', 1, 1},       {"dts", 'd', 1, 1},        {"t", 'd', 0, 1},
    {"lat", 'd', 0, 1},        {"lon", 'd', 0, 1},        {"hdg", 'd', 0, 1},
    {"spd", 'd', 0, 1},        {"odo", 'd', 0, 1},        {"vb", 'd', 0, 1},
    {"ib", 'd', 0, 1},         {"vd", 'd', 0, 1},         {"idr", 'd', 0, 1},
    {"rcode", 'q', 0, 1},      {"rows", 'q', 0, 1},       {"i1", 0, 0, 0},
    {"psi_tab", 'd', 0, 1},    {"aux_at_tab", 'd', 0, 1}, {"time_tab", 'd', 0, 1},
    {"aux_tab", 'd', 0, 1},    {"rec_t", 'f', 1, 1},      {"rec_d", 'f', 1, 1},
    {"rec_ed", 'f', 1, 1},     {"rec_ea", 'f', 1, 1},     {"out", 'd', 1, 2},
    {"outi", 'q', 1, 2},       {"out0", 0, 0, 0},
};

static int kind_ok(const Py_buffer *b, char kind)
{
    const char *f = b->format ? b->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (kind == 'd') return b->itemsize == 8 && f[0] == 'd' && f[1] == 0;
    if (kind == 'f') return b->itemsize == 4 && f[0] == 'f' && f[1] == 0;
    /* int64: 'q' or 'l' (long is 64-bit on LP64 platforms) */
    return b->itemsize == 8 && (f[0] == 'q' || f[0] == 'l') && f[1] == 0;
}

static PyObject *py_run(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != N_ARGS) {
        PyErr_Format(PyExc_TypeError, "run() takes %d arguments (%zd given)", N_ARGS, nargs);
        return NULL;
    }
    Py_buffer buf[N_ARGS];
    int got[N_ARGS] = {0};
    PyObject *result = NULL;
    i64 i1 = 0, out0 = 0;
    for (int a = 0; a < N_ARGS; a++) {
        if (ARGS[a].kind == 0) {
            long long v = PyLong_AsLongLong(args[a]);
            if (v == -1 && PyErr_Occurred()) goto done;
            if (a == 23) i1 = (i64)v; else out0 = (i64)v;
            continue;
        }
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (ARGS[a].writable ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(args[a], &buf[a], flags) < 0) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError,
                         "run(): %s must be a C-contiguous%s numpy array", ARGS[a].name,
                         ARGS[a].writable ? ", writable" : "");
            goto done;
        }
        got[a] = 1;
        if (!kind_ok(&buf[a], ARGS[a].kind) || buf[a].ndim != ARGS[a].ndim) {
            PyErr_Format(PyExc_TypeError, "run(): %s must be a %dD %s array", ARGS[a].name,
                         ARGS[a].ndim,
                         ARGS[a].kind == 'd' ? "float64" : (ARGS[a].kind == 'f' ? "float32" : "int64"));
            goto done;
        }
    }
    {
        K k;
        k.fs = (double *)buf[0].buf;
        k.st = (i64 *)buf[1].buf;
        k.pf = (const double *)buf[2].buf;
        k.pi = (const i64 *)buf[3].buf;
        k.rt = (const double *)buf[4].buf;
        k.same_start = (const i64 *)buf[5].buf;
        k.cand = (const i64 *)buf[6].buf;
        k.unknown = (const i64 *)buf[7].buf;
        k.cur = (i64 *)buf[8].buf;
        k.hits = (i64 *)buf[9].buf;
        k.dts = (double *)buf[10].buf;
        k.nr = buf[4].shape[0];
        k.psi_tab = (const double *)buf[24].buf;
        k.aux_at_tab = (const double *)buf[25].buf;
        k.time_tab = (const double *)buf[26].buf;
        k.aux_tab = (const double *)buf[27].buf;
        k.n_psi = buf[24].shape[0];
        k.n_aux = buf[27].shape[0];
        k.rec_t = (float *)buf[28].buf;
        k.rec_d = (float *)buf[29].buf;
        k.rec_ed = (float *)buf[30].buf;
        k.rec_ea = (float *)buf[31].buf;
        k.cap = buf[28].shape[0];
        k.out = (double *)buf[32].buf;
        k.outi = (i64 *)buf[33].buf;
        k.n_out = buf[32].shape[1];
        k.n_out_base = out0;
        /* the sizes the loop relies on (a wrong call is a TypeError, never a crash) */
        i64 n_in = buf[11].shape[0];
        int bad = buf[0].shape[0] < F_SIZE || buf[1].shape[0] < S_SIZE
            || buf[2].shape[0] < PF_SIZE || buf[3].shape[0] < PI_SIZE
            || buf[4].shape[1] != R_SIZE || buf[5].shape[0] != k.nr || buf[5].shape[1] != k.nr
            || (buf[6].shape[0] > 0 && buf[6].shape[1] != k.nr)
            || buf[7].shape[0] != buf[6].shape[0] || buf[8].shape[0] != k.nr
            || buf[9].shape[0] != k.nr || buf[10].shape[0] < RATE_WINDOW
            || i1 < 0 || i1 > n_in || k.n_psi < 1 || k.n_aux < 1
            || buf[25].shape[0] < k.n_psi || buf[26].shape[0] < k.n_psi
            || buf[29].shape[0] != k.cap || buf[30].shape[0] != k.cap
            || buf[31].shape[0] != k.cap || k.cap < 4 || buf[32].shape[0] != N_OUT
            || buf[33].shape[0] != 3 || buf[33].shape[1] != k.n_out || out0 < 0
            || out0 + (i1 - k.st[S_NEXT]) > k.n_out;
        for (int a = 12; a <= 22 && !bad; a++) bad = buf[a].shape[0] != n_in;
        if (bad) {
            PyErr_SetString(PyExc_ValueError, "run(): array sizes do not fit the kernel's state");
            goto done;
        }
        const i64 *rcode = (const i64 *)buf[21].buf;
        i64 n_codes = buf[7].shape[0];
        for (i64 i = k.st[S_NEXT]; i < i1; i++) {
            if (rcode[i] < 0 || rcode[i] >= n_codes) {
                PyErr_SetString(PyExc_ValueError, "run(): a route code is out of range");
                goto done;
            }
        }
        int ret;
        Py_BEGIN_ALLOW_THREADS
        ret = run_loop(&k, (const double *)buf[11].buf, (const double *)buf[12].buf,
                       (const double *)buf[13].buf, (const double *)buf[14].buf,
                       (const double *)buf[15].buf, (const double *)buf[16].buf,
                       (const double *)buf[17].buf, (const double *)buf[18].buf,
                       (const double *)buf[19].buf, (const double *)buf[20].buf, rcode,
                       (const i64 *)buf[22].buf, i1);
        Py_END_ALLOW_THREADS
        result = PyLong_FromLong(ret);
    }
done:
    for (int a = 0; a < N_ARGS; a++)
        if (got[a]) PyBuffer_Release(&buf[a]);
    return result;
}

static PyObject *py_layout(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    return Py_BuildValue("{s:i,s:i,s:i,s:i,s:i,s:i,s:i,s:i,s:i,s:i}", "F_SIZE", F_SIZE,
                         "S_SIZE", S_SIZE, "PF_SIZE", PF_SIZE, "PI_SIZE", PI_SIZE, "R_SIZE",
                         R_SIZE, "F_PACE0", F_PACE0, "F_INT_NEXT", F_INT_NEXT, "C_HIGH_RATE",
                         C_HIGH_RATE, "P_INT_LO", P_INT_LO, "S_EV_I", S_EV_I);
}

static PyMethodDef METHODS[] = {
    {"run", (PyCFunction)(void (*)(void))py_run, METH_FASTCALL,
     "run(fs, st, pf, pi, rt, same_start, cand, unknown, cur, hits, dts, t, lat, lon, hdg, "
     "spd, odo, vb, ib, vd, idr, rcode, rows, i1, psi_tab, aux_at_tab, time_tab, aux_tab, "
     "rec_t, rec_d, rec_ed, rec_ea, out, outi, out0) -> RET_*: _kernel.run in C."},
    {"layout", py_layout, METH_NOARGS,
     "The state layout's sizes and a few indices, to check against _kernel.py's constants."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef MODULE = {
    PyModuleDef_HEAD_INIT, "_ckernel",
    "The batch kernel's sample loop in C (see _ckernel.c and _kernel.py).", -1, METHODS,
};

PyMODINIT_FUNC PyInit__ckernel(void) { return PyModule_Create(&MODULE); }
