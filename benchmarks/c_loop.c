/* A plain-C baseline of quadlab's default closed loop (benchmarks/bench_engine.py).
 *
 * The same workload as quadlab.simulate_loop / quadlab.simulate_batch with the
 * default SimConfig: the quaternion plant (position, velocity, unit quaternion, body rates)
 * integrated with RK4 at dt, renormalised after every step, the Z-Y-X Euler angles (phi and
 * psi unwrapped) and Euler rates derived from it after every step; the built-in cascade
 * (x/y position loop -> roll/pitch set-points, z, roll, pitch, yaw PIDs in quadlab's
 * parallel form) every n_sub steps with its command held; the mixer (w^2 = Minv U, limit
 * flags; with rotors on: clipping, first-order motor lag, U = M w^2); the external force,
 * wind and drag terms and the rotor gyroscopic torque; the per-step checks (NaN/inf,
 * |position|, |velocity|, |body rate|) and the per-period flight checks (tilt dwell, body
 * rate, distance from the reference). Not covered: the Euler-angle plants, a ground,
 * disturbance schedules, sensor noise and control delay (all off by default).
 *
 * The arithmetic follows quadlab's compiled core operation by operation (same order, no
 * contraction into FMAs: compile with -ffp-contract=off), so the states agree to the last
 * bits; atan2 is quadlab's own branch-free version (Cephes' rational approximation, see
 * quadlab.lanes.atan2v); build with -DQL_LIBM_ATAN2 for libm's atan2 instead (the final
 * states then differ by about 1e-15).
 *
 * Entry points (for ctypes):
 *   ql_single: one flight, recording every physics step as quadlab's 35-column rows;
 *   ql_batch:  N members (OpenMP over the members with -fopenmp), quadlab's summary rows
 *              (status, t_end, saturation fraction, peaks, final state, streaming step
 *              metrics of the six loops).
 *
 * Array layouts (doubles, row-major), per member:
 *   plant[12]: m, g, l, Ixx, Iyy, Izz, sigma, 1/m, 1/Ixx, 1/Iyy, 1/Izz, Jr
 *   mix[32]:   M (4x4, U = M w^2) then Minv (4x4)
 *   act[4]:    rotors on (1/0), w_min^2, w_max^2, motor tau (s)
 *   ctrl[4]:   tilt compensation (1/0), tilt_max (rad), controller's m, controller's g
 * shared:
 *   pid[6*13]: per loop x, y, z, roll, pitch, yaw: kp, ki, kd, n (0: none), b, c, u_min,
 *              u_max, kb, c_i, c_d, anti-windup (0 none, 1 clamping, 2 back-calc), h
 *   active[6]: loops on (1/0); ref[6]: x, y, z, phi, theta, psi set-points (constant)
 *   lim[7]:    max |position|, max |velocity|, max |body rate|, cos(max tilt), tilt dwell,
 *              max body rate (flight check), max distance from the reference
 *   env[8]:    force (3, N, world), wind (3, m/s), linear and quadratic drag coefficients
 *   x0[12]:    the initial state, thesis order
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#define OK 0
#define NAN_ 1
#define DIVERGED 2
#define OUT 3
#define TILT 7
#define SPIN 8
#define FAR 9

#define N_COLS 35
#define N_MET 10
#define N_SUMMARY (19 + 6 * N_MET)

static const double PI_ = 3.14159265358979323846;

/* ------------------------------------------------------------------ atan2 */
#ifdef QL_LIBM_ATAN2
static double atan2v(double y, double x) { return atan2(y, x); }
#else
static const double AP0 = -8.750608600031904122785e-1, AP1 = -1.615753718733365076637e1,
                    AP2 = -7.500855792314704667340e1, AP3 = -1.228866684490136173410e2,
                    AP4 = -6.485021904942025371773e1;
static const double AQ0 = 2.485846490142306297962e1, AQ1 = 1.650270098316988542046e2,
                    AQ2 = 4.328810604912902668951e2, AQ3 = 4.853903996359136964868e2,
                    AQ4 = 1.945506571482613964425e2;
static const double MOREBITS = 6.123233995736765886130e-17;

static inline double atan2v(double y, double x)
{
    double ax = fabs(x), ay = fabs(y);
    int big = ay > ax;
    double t = big ? ax / ay : (ax > 0.0 ? ay / ax : 0.0);
    int hi = t > 0.66;
    double r = hi ? (t - 1.0) / (t + 1.0) : t;
    double z = r * r;
    double num = (((AP0 * z + AP1) * z + AP2) * z + AP3) * z + AP4;
    double den = ((((z + AQ0) * z + AQ1) * z + AQ2) * z + AQ3) * z + AQ4;
    double a = r + r * (z * num / den);
    a = hi ? (0.25 * PI_ + (a + 0.5 * MOREBITS)) : a;
    a = big ? ((0.5 * PI_ - a) + MOREBITS) : a;
    a = x < 0.0 ? PI_ - a : a;
    return y < 0.0 ? -a : a;
}
#endif

/* ------------------------------------------------------------------ plant */
/* derivative of the quaternion plant at y (pos 3, vel 3, q 4, omega 3) */
static inline void qderiv(const double *y, const double *u, const double *p, const double *f,
                          double *d)
{
    double v0 = y[3], v1 = y[4], v2 = y[5];
    double q0 = y[6], q1 = y[7], q2 = y[8], q3 = y[9];
    double w0 = y[10], w1 = y[11], w2 = y[12];
    double minv = p[7], g = p[1], arm = p[2], sigma = p[6];
    double r13 = 2.0 * (q1 * q3 + q0 * q2);
    double r23 = 2.0 * (q2 * q3 - q0 * q1);
    double r33 = 1.0 - 2.0 * (q1 * q1 + q2 * q2);
    double su = sigma * u[0] * minv;
    double rx = v0 - f[3], ry = v1 - f[4], rz = v2 - f[5];
    double c = f[6] + f[7] * sqrt(rx * rx + ry * ry + rz * rz);
    d[0] = v0;
    d[1] = v1;
    d[2] = v2;
    d[3] = su * r13 + (f[0] - c * rx) * minv;
    d[4] = su * r23 + (f[1] - c * ry) * minv;
    d[5] = su * r33 - sigma * g + (f[2] - c * rz) * minv;
    d[6] = -0.5 * (q1 * w0 + q2 * w1 + q3 * w2);
    d[7] = 0.5 * (q0 * w0 + q2 * w2 - q3 * w1);
    d[8] = 0.5 * (q0 * w1 - q1 * w2 + q3 * w0);
    d[9] = 0.5 * (q0 * w2 + q1 * w1 - q2 * w0);
    double tx = arm * u[1] - f[8] * w1;
    double ty = arm * u[2] + f[8] * w0;
    d[10] = (tx - (p[5] - p[4]) * w1 * w2) * p[8];
    d[11] = (ty - (p[3] - p[5]) * w2 * w0) * p[9];
    d[12] = (u[3] - (p[4] - p[3]) * w0 * w1) * p[10];
}

static inline void rk4(double *y, const double *u, const double *p, const double *f, double dt)
{
    double k1[13], k2[13], k3[13], k4[13], t[13];
    double h2 = 0.5 * dt;
    qderiv(y, u, p, f, k1);
    for (int i = 0; i < 13; i++) t[i] = y[i] + h2 * k1[i];
    qderiv(t, u, p, f, k2);
    for (int i = 0; i < 13; i++) t[i] = y[i] + h2 * k2[i];
    qderiv(t, u, p, f, k3);
    for (int i = 0; i < 13; i++) t[i] = y[i] + dt * k3[i];
    qderiv(t, u, p, f, k4);
    double c = dt / 6.0;
    for (int i = 0; i < 13; i++) y[i] = y[i] + c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* the quaternion plant's state from an Euler state (thesis order) */
static void q_from_euler(const double *x, double *y)
{
    double phi = x[6], th = x[8], psi = x[10];
    double dphi = x[7], dth = x[9], dpsi = x[11];
    for (int i = 0; i < 3; i++) {
        y[i] = x[2 * i];
        y[3 + i] = x[2 * i + 1];
    }
    double cf = cos(0.5 * phi), sf = sin(0.5 * phi);
    double ct = cos(0.5 * th), st = sin(0.5 * th);
    double cp = cos(0.5 * psi), sp = sin(0.5 * psi);
    y[6] = cf * ct * cp + sf * st * sp;
    y[7] = sf * ct * cp - cf * st * sp;
    y[8] = cf * st * cp + sf * ct * sp;
    y[9] = cf * ct * sp - sf * st * cp;
    double sphi = sin(phi), cphi = cos(phi), sth = sin(th), cth = cos(th);
    y[10] = dphi - sth * dpsi;
    y[11] = cphi * dth + cth * sphi * dpsi;
    y[12] = -sphi * dth + cth * cphi * dpsi;
}

/* renormalise q and derive the Euler state x (phi, psi unwrapped from x's previous values) */
static inline void euler_from_q(double *y, double *x)
{
    double q0 = y[6], q1 = y[7], q2 = y[8], q3 = y[9];
    double inv = 1.0 / sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
    q0 = q0 * inv;
    q1 = q1 * inv;
    q2 = q2 * inv;
    q3 = q3 * inv;
    y[6] = q0;
    y[7] = q1;
    y[8] = q2;
    y[9] = q3;
    x[0] = y[0];
    x[2] = y[1];
    x[4] = y[2];
    x[1] = y[3];
    x[3] = y[4];
    x[5] = y[5];
    double two_pi = 2.0 * PI_;
    double r32 = 2.0 * (q0 * q1 + q2 * q3);
    double r33 = 1.0 - 2.0 * (q1 * q1 + q2 * q2);
    double sn = 2.0 * (q0 * q2 - q3 * q1);
    double phi = atan2v(r32, r33);
    phi -= two_pi * floor((phi - x[6]) / two_pi + 0.5);
    double cth = sqrt(r32 * r32 + r33 * r33);
    double th = atan2v(sn, cth);
    double psi = atan2v(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3));
    psi -= two_pi * floor((psi - x[10]) / two_pi + 0.5);
    x[6] = phi;
    x[8] = th;
    x[10] = psi;
    double w0 = y[10], w1 = y[11], w2 = y[12];
    int ok = cth > 1e-12;
    double sphi = ok ? r32 / cth : 0.0;
    double cphi = ok ? r33 / cth : 1.0;
    double a = (sphi * w1 + cphi * w2) / (ok ? cth : 1e-12);
    x[7] = w0 + a * sn;
    x[9] = cphi * w1 - sphi * w2;
    x[11] = a;
}

/* NaN/inf, |position|, |velocity|, |body rate| after every physics step */
static inline int check_q(const double *y, const double *lim)
{
    double total = 0.0;
    for (int i = 0; i < 13; i++) total += y[i];
    if (!isfinite(total)) return NAN_;
    for (int i = 0; i < 3; i++)
        if (fabs(y[i]) > lim[0]) return OUT;
    for (int i = 0; i < 3; i++)
        if (fabs(y[3 + i]) > lim[1]) return DIVERGED;
    for (int i = 0; i < 3; i++)
        if (fabs(y[10 + i]) > lim[2]) return DIVERGED;
    return OK;
}

/* tilt dwell, body rate and distance from the reference, once per control period */
static inline int flight_check_q(const double *y, const double *lim, const double *ref6,
                                 double *tilted, double h)
{
    double q1 = y[7], q2 = y[8];
    if (1.0 - 2.0 * (q1 * q1 + q2 * q2) < lim[3]) {
        *tilted += h;
        if (*tilted > lim[4] + 1e-9) return TILT;
    } else {
        *tilted = 0.0;
    }
    double r2 = 0.0;
    for (int i = 0; i < 3; i++) r2 += y[10 + i] * y[10 + i];
    if (r2 > lim[5] * lim[5]) return SPIN;
    double d2 = 0.0;
    for (int a = 0; a < 3; a++) {
        double d = y[a] - ref6[a];
        d2 += d * d;
    }
    if (d2 > lim[6] * lim[6]) return FAR;
    return OK;
}

/* ------------------------------------------------------------------ controller */
enum { K_P, K_I, K_D, K_N, K_B, K_C, K_UMIN, K_UMAX, K_KB, K_CI, K_CD, K_AW, K_H };

/* one sample of quadlab's discrete parallel PID; s = [s_i, s_d, e_prev] */
static inline double pid_step(const double *P, double *s, double r, double y, double *u_raw)
{
    double h = P[K_H];
    double e = r - y;
    double ed = P[K_C] * r - y;
    double up = P[K_P] * (P[K_B] * r - y);
    double ui = s[0] + P[K_CI] * P[K_I] * h * e;
    double n = P[K_N], ud, new_sd;
    if (n > 0.0) {
        ud = n * (P[K_D] * ed - s[1]) / (1.0 + n * h * P[K_CD]);
        new_sd = s[1] + h * ud;
    } else {
        ud = P[K_D] * (ed - s[2]) / h;
        new_sd = s[1];
    }
    double u = up + ui + ud;
    double u_sat = u;
    if (u_sat > P[K_UMAX])
        u_sat = P[K_UMAX];
    else if (u_sat < P[K_UMIN])
        u_sat = P[K_UMIN];
    double di = P[K_I] * h * e;
    if (P[K_AW] == 1.0) {
        if (u_sat != u && di * (u - u_sat) > 0.0) di = 0.0;
    } else if (P[K_AW] == 2.0) {
        di += h * P[K_KB] * (u_sat - u);
    }
    s[0] = s[0] + di;
    s[1] = new_sd;
    s[2] = ed;
    *u_raw = u;
    return u_sat;
}

static inline double clip(double v, double lo, double hi)
{
    /* numba's min(max(v, lo), hi) */
    double m = v > lo ? v : lo;
    return m < hi ? m : hi;
}

/* the cascade: U into u, the roll/pitch set-points used into att */
static inline void cascade(const double *x, const double *ref, const double *pid,
                           double cs[6][3], const int64_t *active, const double *ctrl,
                           double sigma, double *u, double *att)
{
    double raw;
    double phi_d = ref[3], theta_d = ref[4];
    double m = ctrl[2], g = ctrl[3];
    if (active[0] == 1) {
        double ax = pid_step(pid + 0 * 13, cs[0], ref[0], x[0], &raw);
        double ay = pid_step(pid + 1 * 13, cs[1], ref[1], x[2], &raw);
        double c = cos(x[10]), s = sin(x[10]), tm = ctrl[1];
        theta_d = clip(sigma * (c * ax + s * ay) / g, -tm, tm);
        phi_d = clip(sigma * (s * ax - c * ay) / g, -tm, tm);
    }
    att[0] = phi_d;
    att[1] = theta_d;
    double uz = 0.0;
    if (active[2] == 1) uz = pid_step(pid + 2 * 13, cs[2], ref[2], x[4], &raw);
    double u1 = m * g + uz;
    if (ctrl[0] != 0.0) {
        double tilt = cos(x[6]) * cos(x[8]);
        if (tilt < 0.5) tilt = 0.5;
        u1 = u1 / tilt;
    }
    u[0] = u1;
    u[1] = u[2] = u[3] = 0.0;
    if (active[3] == 1) u[1] = pid_step(pid + 3 * 13, cs[3], phi_d, x[6], &raw);
    if (active[4] == 1) u[2] = pid_step(pid + 4 * 13, cs[4], theta_d, x[8], &raw);
    if (active[5] == 1) u[3] = pid_step(pid + 5 * 13, cs[5], ref[5], x[10], &raw);
}

/* rotor commands w = sqrt(Minv U) with limit flags (clipped with rotors on) */
static inline int rotor_command(const double *u, const double *minv, double w2_min,
                                double w2_max, double *w, int *sat, int clipping)
{
    int n_sat = 0;
    for (int k = 0; k < 4; k++) {
        double w2 = minv[4 * k] * u[0] + minv[4 * k + 1] * u[1] + minv[4 * k + 2] * u[2]
                    + minv[4 * k + 3] * u[3];
        int s = 0;
        if (w2 < w2_min) {
            s = 1;
            if (clipping) w2 = w2_min;
        } else if (w2 > w2_max) {
            s = 1;
            if (clipping) w2 = w2_max;
        }
        if (w2 < 0.0) w2 = 0.0;
        sat[k] = s;
        n_sat += s;
        w[k] = sqrt(w2);
    }
    return n_sat;
}

/* ------------------------------------------------------------------ streaming metrics */
typedef struct {
    double a, k0, ref, ini, del, pe, pe2, pte, iae, ise, itae, ps, ptau, t10, t50, t90, maxs,
        tmax, lotau, lodev, aftau, afdev, lastout, laste, lotau5, lodev5, aftau5, afdev5,
        lastout5, idel;
} metric_t;

static void metric_init(metric_t *M, double k0, double ref)
{
    *M = (metric_t){0};
    M->a = k0 >= 0 ? 1.0 : 0.0;
    M->k0 = k0;
    M->ref = ref;
    M->t10 = M->t50 = M->t90 = NAN;
    M->maxs = -INFINITY;
    M->lotau = M->aftau = M->lotau5 = M->aftau5 = NAN;
}

static inline double crossing(double t_cross, double s, double s0, double tau, double tau0,
                              double level)
{
    if (isnan(t_cross) && s >= level) {
        if (tau == 0.0) return 0.0;
        double frac = s != s0 ? (level - s0) / (s - s0) : 1.0;
        return tau0 + frac * (tau - tau0);
    }
    return t_cross;
}

static inline void band(double dev, double tau, double b, double *out, double *t_out,
                        double *dev_out, double *t_after, double *dev_after)
{
    if (*out == 1.0) {
        *t_after = tau;
        *dev_after = dev;
    }
    *out = 0.0;
    if (dev > b) {
        *t_out = tau;
        *dev_out = dev;
        *out = 1.0;
    }
}

/* fold sample k (time k dt, output y) into a loop's metrics */
static inline void metric_update(metric_t *M, long k, double dt, double y)
{
    if (M->a == 0.0) return;
    long k0 = (long)M->k0;
    if (k < k0) return;
    double tau = k * dt - k0 * dt;
    if (k == k0) {
        M->ini = y;
        M->del = M->ref - y;
        M->idel = M->ref != y ? 1.0 / (M->ref - y) : 0.0;
    }
    double e = M->ref - y, ae = fabs(e);
    if (k > k0) {
        double h = tau - M->ptau;
        M->iae += 0.5 * h * (M->pe + ae);
        M->ise += 0.5 * h * (M->pe2 + e * e);
        M->itae += 0.5 * h * (M->pte + tau * ae);
    }
    M->pe = ae;
    M->pe2 = e * e;
    M->pte = tau * ae;
    M->laste = e;
    if (M->del != 0.0) {
        double s = (y - M->ini) * M->idel;
        M->t10 = crossing(M->t10, s, M->ps, tau, M->ptau, 0.1);
        M->t50 = crossing(M->t50, s, M->ps, tau, M->ptau, 0.5);
        M->t90 = crossing(M->t90, s, M->ps, tau, M->ptau, 0.9);
        if (s > M->maxs) {
            M->maxs = s;
            M->tmax = tau;
        }
        double dev = fabs(s - 1.0);
        band(dev, tau, 0.02, &M->lastout, &M->lotau, &M->lodev, &M->aftau, &M->afdev);
        band(dev, tau, 0.05, &M->lastout5, &M->lotau5, &M->lodev5, &M->aftau5, &M->afdev5);
        M->ps = s;
    }
    M->ptau = tau;
}

static double settling(double still_out, double t_last_out, double dev_last_out,
                       double t_after, double dev_after, double b)
{
    if (still_out == 1.0) return NAN;
    if (isnan(t_last_out)) return 0.0;
    double frac = dev_last_out != dev_after ? (dev_last_out - b) / (dev_last_out - dev_after)
                                            : 1.0;
    return t_last_out + frac * (t_after - t_last_out);
}

static void metric_final(const metric_t *M, double *out)
{
    if (M->a == 0.0) {
        for (int j = 0; j < N_MET; j++) out[j] = NAN;
        return;
    }
    out[7] = M->iae;
    out[8] = M->ise;
    out[9] = M->itae;
    out[6] = M->laste;
    if (M->del == 0.0 || M->lastout5 == 1.0) {
        for (int j = 0; j < 6; j++) out[j] = NAN;
        return;
    }
    out[0] = !(isnan(M->t10) || isnan(M->t90)) ? M->t90 - M->t10 : NAN;
    double over = M->maxs - 1.0;
    out[1] = (over > 0.0 ? over : 0.0) * 100.0;
    out[2] = settling(M->lastout, M->lotau, M->lodev, M->aftau, M->afdev, 0.02);
    out[3] = settling(M->lastout5, M->lotau5, M->lodev5, M->aftau5, M->afdev5, 0.05);
    out[4] = M->t50;
    out[5] = M->tmax;
}

/* ------------------------------------------------------------------ the member loop */
static const double SPIN_DIR[4] = {-1.0, 1.0, -1.0, 1.0};
/* state column of the loops x, y, z, roll, pitch, yaw */
static const int LOOP_COL[6] = {0, 2, 4, 6, 8, 10};

static inline void record_row(double *rec, long k, double dt, const double *x, const double *u,
                              const double *u_cmd, const double *w, const int *sat,
                              const double *ref6)
{
    double *r = rec + (size_t)k * N_COLS;
    r[0] = k * dt;
    for (int i = 0; i < 12; i++) r[1 + i] = x[i];
    for (int i = 0; i < 4; i++) {
        r[13 + i] = u[i];
        r[17 + i] = u_cmd[i];
        r[21 + i] = w[i];
        r[25 + i] = sat[i];
    }
    for (int i = 0; i < 6; i++) r[29 + i] = ref6[i];
}

/* One member. rec (NULL: none) receives (n_ctrl n_sub + 1) rows of N_COLS; summary (NULL:
 * none) the N_SUMMARY values with the streaming metrics (k0m, refm: start index and final
 * reference per loop). Returns the status; *kend the last step index, xf the final state.
 */
static int run_member(const double *plant, const double *mix, const double *act,
                      const double *ctrl, const double *pid, const int64_t *active,
                      const double *ref, const double *lim, const double *env,
                      const double *x0, double dt, long n_sub, long n_ctrl, double *xf,
                      long *kend, double *rec, double *summary, const double *k0m,
                      const double *refm)
{
    double p[12], y[13], x[12], u[4] = {0}, f[9];
    double cs[6][3] = {{0}};
    double u_cmd[4] = {0}, w_cmd[4], w_state[4], ref6[6], att[2], peak[4] = {0};
    int sat[4] = {0};
    const double *M = mix, *Minv = mix + 16;
    int rotors = act[0] == 1.0, lag = rotors && act[3] > 0.0;
    double decay = lag ? exp(-dt / act[3]) : 0.0;
    double h = n_sub * dt, tilted = 0.0, stats = 0.0;
    metric_t met[6];
    for (int i = 0; i < 12; i++) {
        p[i] = plant[i];
        x[i] = x0[i];
    }
    for (int i = 0; i < 8; i++) f[i] = env[i];
    f[8] = 0.0;
    double jr_sigma = p[11] * p[6];
    q_from_euler(x, y);
    for (int r = 0; r < 4; r++) {
        /* the plant's hover rotor speeds until the first command */
        double w2 = Minv[4 * r] * (p[0] * p[1]);
        w_cmd[r] = w_state[r] = sqrt(w2 > 0.0 ? w2 : 0.0);
    }
    if (summary)
        for (int c = 0; c < 6; c++) metric_init(&met[c], k0m[c], refm[c]);
    int status = OK;
    long k = 0, kf = n_ctrl * n_sub;
    for (long i = 0; i < n_ctrl && status == OK; i++) {
        cascade(x, ref, pid, cs, active, ctrl, p[6], u_cmd, att);
        for (int c = 0; c < 6; c++) ref6[c] = ref[c];
        ref6[3] = att[0];
        ref6[4] = att[1];
        for (int j = 0; j < 4; j++)
            if (fabs(u_cmd[j]) > peak[j]) peak[j] = fabs(u_cmd[j]);
        int any_sat = rotor_command(u_cmd, Minv, act[1], act[2], w_cmd, sat, rotors) > 0;
        if (rotors && !lag)
            for (int j = 0; j < 4; j++) w_state[j] = w_cmd[j];
        for (int j = 0; j < 4; j++) {
            if (rotors) {
                double acc = 0.0;
                for (int r = 0; r < 4; r++) acc += M[4 * j + r] * w_state[r] * w_state[r];
                u[j] = acc;
            } else {
                u[j] = u_cmd[j];
            }
        }
        for (long j = 0; j < n_sub; j++) {
            k = i * n_sub + j;
            if (lag)
                for (int a = 0; a < 4; a++) {
                    double acc = 0.0;
                    for (int r = 0; r < 4; r++) acc += M[4 * a + r] * w_state[r] * w_state[r];
                    u[a] = acc;
                }
            if (jr_sigma != 0.0) {
                double omega_r = 0.0;
                for (int r = 0; r < 4; r++) omega_r += SPIN_DIR[r] * (rotors ? w_state[r]
                                                                               : w_cmd[r]);
                f[8] = jr_sigma * omega_r;
            }
            if (rec) record_row(rec, k, dt, x, u, u_cmd, rotors ? w_state : w_cmd, sat, ref6);
            if (summary)
                for (int c = 0; c < 6; c++) metric_update(&met[c], k, dt, x[LOOP_COL[c]]);
            stats += any_sat;
            rk4(y, u, p, f, dt);
            euler_from_q(y, x);
            if (lag)
                for (int a = 0; a < 4; a++)
                    w_state[a] = w_cmd[a] + (w_state[a] - w_cmd[a]) * decay;
            status = check_q(y, lim);
            if (status != OK) break;
        }
        if (status == OK) status = flight_check_q(y, lim, ref6, &tilted, h);
    }
    if (status == OK) {
        k = kf;
        if (rec) record_row(rec, kf, dt, x, u, u_cmd, rotors ? w_state : w_cmd, sat, ref6);
        if (summary)
            for (int c = 0; c < 6; c++) metric_update(&met[c], kf, dt, x[LOOP_COL[c]]);
    }
    for (int i = 0; i < 12; i++) xf[i] = x[i];
    *kend = k;
    if (summary) {
        summary[0] = status;
        summary[1] = k * dt;
        summary[2] = stats / (k + 1);
        for (int j = 0; j < 4; j++) summary[3 + j] = peak[j];
        for (int j = 0; j < 12; j++) summary[7 + j] = x[j];
        for (int c = 0; c < 6; c++) metric_final(&met[c], summary + 19 + c * N_MET);
    }
    return status;
}

/* ------------------------------------------------------------------ entry points */
int ql_single(const double *plant, const double *mix, const double *act, const double *ctrl,
              const double *pid, const int64_t *active, const double *ref, const double *lim,
              const double *env, const double *x0, double dt, long n_sub, long n_ctrl,
              double *xf, long *kend, double *rec)
{
    return run_member(plant, mix, act, ctrl, pid, active, ref, lim, env, x0, dt, n_sub, n_ctrl,
                      xf, kend, rec, NULL, NULL, NULL);
}

void ql_batch(long n, const double *plant, const double *mix, const double *act,
              const double *ctrl, const double *pid, const int64_t *active, const double *ref,
              const double *lim, const double *env, const double *x0, double dt, long n_sub,
              long n_ctrl, const double *k0m, const double *refm, double *summary)
{
#pragma omp parallel for schedule(dynamic, 8)
    for (long b = 0; b < n; b++) {
        double xf[12];
        long kend;
        run_member(plant + 12 * b, mix + 32 * b, act + 4 * b, ctrl + 4 * b, pid, active, ref,
                   lim, env, x0, dt, n_sub, n_ctrl, xf, &kend, NULL, summary + N_SUMMARY * b,
                   k0m, refm);
    }
}

int ql_openmp(void)
{
#ifdef _OPENMP
    return 1;
#else
    return 0;
#endif
}
