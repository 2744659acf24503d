"""The compiled simulation core (numba): integrators, the closed-loop member run, batches.

One source for every path: :func:`run_member` is the whole closed loop of one
vehicle with the built-in cascade; :mod:`quadlab.sim` calls it for a single
simulation and :func:`run_batch` calls it for each member of a batch, in
parallel over the cores (``prange``). A Python controller uses
:func:`python_interval` between its control instants. Everything runs as plain
Python under ``NUMBA_DISABLE_JIT=1``.

Per member, the loop at every control instant ``t_i = i h``:

1. the references of the schedule at ``t_i``;
2. the external force: force steps of the schedule plus first-order
   Gauss-Markov turbulence (``F <- a F + std sqrt(1 - a^2) n``, ``a = exp(-h/tau)``);
3. the payload change (plant mass ``m + dm`` from its time on);
4. the measurement ``x + bias + std * n`` (sensor noise and bias);
5. the cascade's command from the measurement, through a delay of ``d`` samples
   (the hover command before the first one arrives);
6. rotor commands (mixer, limits), then ``n_sub`` physics steps with the
   command held, each recorded (``REC``) and/or folded into streaming step
   metrics (``MS``) and checked for NaN, divergence and bounds.

Random numbers come from a xorshift64* generator seeded per member, so a
member's numbers do not depend on which thread runs it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .controllers.cascade import cascade_step
from .mixer import rotor_command_core
from .model import el_accel, ne_accel

# status codes
OK, NAN, DIVERGED, OUT, GIMBAL, CTRL = 0, 1, 2, 3, 4, 5

# columns of a record row: t, x (12), u applied (4), u commanded (4), w (4), sat (4), ref (6)
C_T, C_X, C_UA, C_UC, C_W, C_S, C_R = 0, 1, 13, 17, 21, 25, 29
N_COLS = 35

# environment vector
(E_TURB_STD, E_TURB_TAU, E_PAY_T, E_PAY_DM, E_DELAY, E_SENSOR, E_WX, E_WY, E_WZ, E_CLIN,
 E_CQUAD, E_GUST_T0, E_GUST_T, E_GUST_X, E_GUST_Y, E_GUST_Z, E_GYRO) = range(17)
N_ENV = 17

# external-effects vector held over a physics step: force (N, world), wind velocity (m/s,
# world), linear and quadratic drag coefficients, and sigma * Jr * (sum of signed rotor
# speeds) for the rotor gyroscopic torque
X_FX, X_FY, X_FZ, X_WX, X_WY, X_WZ, X_CLIN, X_CQUAD, X_GYRO = range(9)
N_EXT = 9
#: spin of motors 1..4 seen from above (+1 counter-clockwise), as quadlab.mixer.SPIN
_SPIN = (-1.0, 1.0, -1.0, 1.0)

# streaming metrics: state per loop, and the output per loop
N_MS = 30
METRIC_FIELDS = ("rise_time", "overshoot_pct", "settling_time_2pct", "settling_time_5pct",
                 "dead_time", "peak_time", "steady_state_error", "iae", "ise", "itae")
N_MET = 10
# summary row: status, t_end, saturation fraction, peak |U| (4), final x (12), metrics (6 x 10)
S_STATUS, S_TEND, S_SAT, S_PEAK, S_XF, S_MET = 0, 1, 2, 3, 7, 19
N_SUMMARY = 19 + 6 * N_MET
# (state column, reference column) of the loops x, y, z, roll, pitch, yaw
LOOP_COLS = ((0, 0), (2, 1), (4, 2), (6, 3), (8, 4), (10, 5))


# ----------------------------------------------------------------- random numbers
@njit(cache=True, error_model="numpy")
def rng_seed(state, seed):
    """Seed a xorshift64* state (uint64 array of 1) from any int via splitmix64."""
    z = np.uint64(seed) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    if z == np.uint64(0):
        z = np.uint64(0x2545F4914F6CDD1D)
    state[0] = z


@njit(cache=True, error_model="numpy")
def rng_uniform(state):
    """A uniform number in [0, 1) (53 bits)."""
    x = state[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    state[0] = x
    r = x * np.uint64(0x2545F4914F6CDD1D)
    return float(r >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, error_model="numpy")
def rng_normal(state):
    """A standard normal number (Box-Muller)."""
    u1 = rng_uniform(state)
    u2 = rng_uniform(state)
    if u1 < 1e-300:
        u1 = 1e-300
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# ----------------------------------------------------------------- integration
@njit(cache=True, error_model="numpy")
def _acc(model, q, v, u, p, f):
    """Accelerations (6) and cos(theta) at positions/angles ``q`` and rates ``v``.

    ``u``, ``p`` and ``f`` (the external-effects vector) are tuples of scalars. ``f`` adds
    the external force, the aerodynamic drag ``-c_lin v_r - c_quad |v_r| v_r`` of the air
    velocity ``v_r = v - wind``, and the rotor gyroscopic torque
    ``-sigma Jr Omega_r (omega x e3)`` (omega the body rates).
    """
    u1, u2, u3, u4 = u[0], u[1], u[2], u[3]
    gyro = f[8]
    if gyro != 0.0:
        sphi = math.sin(q[3])
        cphi = math.cos(q[3])
        sth = math.sin(q[4])
        cth = math.cos(q[4])
        wx = v[3] - sth * v[5]
        wy = cphi * v[4] + cth * sphi * v[5]
        # tau = -gyro (omega x e3) = (-gyro wy, gyro wx, 0), as thrust differences (/ l)
        u2 = u2 - gyro * wy / p[2]
        u3 = u3 + gyro * wx / p[2]
    if model == 0:
        a = el_accel(q[3], q[4], q[5], v[3], v[4], v[5], u1, u2, u3, u4, p[7], p[1],
                     p[2], p[3], p[4], p[5], p[6])
    else:
        a = ne_accel(q[3], q[4], q[5], v[3], v[4], v[5], u1, u2, u3, u4, p[7], p[1],
                     p[2], p[3], p[4], p[5], p[8], p[9], p[10], p[6])
    fx, fy, fz = f[0], f[1], f[2]
    if f[6] != 0.0 or f[7] != 0.0:
        rx, ry, rz = v[0] - f[3], v[1] - f[4], v[2] - f[5]
        speed = math.sqrt(rx * rx + ry * ry + rz * rz)
        c = f[6] + f[7] * speed
        fx -= c * rx
        fy -= c * ry
        fz -= c * rz
    inv_m = p[7]
    return (a[0] + fx * inv_m, a[1] + fy * inv_m, a[2] + fz * inv_m, a[3], a[4], a[5], a[6])


@njit(cache=True, error_model="numpy")
def integrate_step(x, u, p, dt, method, model, fext):
    """Advance ``x`` in place by one step ``dt`` with ``u`` and the effects ``fext`` held.

    ``method``: 0 explicit Euler, 1 RK2 (explicit midpoint), 2 RK4. The right-hand
    side is the model (``model`` 0 Euler-Lagrange, 1 Newton-Euler) plus the external
    effects ``fext`` (length ``N_EXT``: force, wind and drag, rotor gyroscopic torque).
    The stages are kept in scalars (tuples), not arrays. Returns ``|cos(theta)|`` at the
    start of the step.
    """
    u = (u[0], u[1], u[2], u[3])
    p = (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10])
    fext = (fext[0], fext[1], fext[2], fext[3], fext[4], fext[5], fext[6], fext[7], fext[8])
    q1 = (x[0], x[2], x[4], x[6], x[8], x[10])
    v1 = (x[1], x[3], x[5], x[7], x[9], x[11])
    a1 = _acc(model, q1, v1, u, p, fext)
    cth = abs(a1[6])
    if method == 0:
        for j in range(6):
            x[2 * j] = q1[j] + dt * v1[j]
            x[2 * j + 1] = v1[j] + dt * a1[j]
        return cth
    h2 = 0.5 * dt
    q2 = (q1[0] + h2 * v1[0], q1[1] + h2 * v1[1], q1[2] + h2 * v1[2], q1[3] + h2 * v1[3],
          q1[4] + h2 * v1[4], q1[5] + h2 * v1[5])
    v2 = (v1[0] + h2 * a1[0], v1[1] + h2 * a1[1], v1[2] + h2 * a1[2], v1[3] + h2 * a1[3],
          v1[4] + h2 * a1[4], v1[5] + h2 * a1[5])
    a2 = _acc(model, q2, v2, u, p, fext)
    if method == 1:
        for j in range(6):
            x[2 * j] = q1[j] + dt * v2[j]
            x[2 * j + 1] = v1[j] + dt * a2[j]
        return cth
    q3 = (q1[0] + h2 * v2[0], q1[1] + h2 * v2[1], q1[2] + h2 * v2[2], q1[3] + h2 * v2[3],
          q1[4] + h2 * v2[4], q1[5] + h2 * v2[5])
    v3 = (v1[0] + h2 * a2[0], v1[1] + h2 * a2[1], v1[2] + h2 * a2[2], v1[3] + h2 * a2[3],
          v1[4] + h2 * a2[4], v1[5] + h2 * a2[5])
    a3 = _acc(model, q3, v3, u, p, fext)
    q4 = (q1[0] + dt * v3[0], q1[1] + dt * v3[1], q1[2] + dt * v3[2], q1[3] + dt * v3[3],
          q1[4] + dt * v3[4], q1[5] + dt * v3[5])
    v4 = (v1[0] + dt * a3[0], v1[1] + dt * a3[1], v1[2] + dt * a3[2], v1[3] + dt * a3[3],
          v1[4] + dt * a3[4], v1[5] + dt * a3[5])
    a4 = _acc(model, q4, v4, u, p, fext)
    c = dt / 6.0
    for j in range(6):
        x[2 * j] = q1[j] + c * (v1[j] + 2.0 * v2[j] + 2.0 * v3[j] + v4[j])
        x[2 * j + 1] = v1[j] + c * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j])
    return cth


@njit(cache=True, error_model="numpy")
def _check(x, bounds):
    total = 0.0
    for i in range(12):
        total += x[i]
    if not math.isfinite(total):  # a NaN or an infinity anywhere makes the sum non-finite
        return NAN
    if abs(x[0]) > bounds[0] or abs(x[2]) > bounds[0] or abs(x[4]) > bounds[0]:
        return OUT
    if abs(x[1]) > bounds[1] or abs(x[3]) > bounds[1] or abs(x[5]) > bounds[1]:
        return DIVERGED
    if abs(x[7]) > bounds[2] or abs(x[9]) > bounds[2] or abs(x[11]) > bounds[2]:
        return DIVERGED
    return OK


# ----------------------------------------------------------------- streaming metrics
# state layout per loop
(_A, _K0, _REF, _INI, _DEL, _PE, _PE2, _PTE, _IAE, _ISE, _ITAE, _PS, _PTAU, _T10, _T50, _T90,
 _MAXS, _TMAX, _LOTAU, _LODEV, _AFTAU, _AFDEV, _LASTOUT, _LASTE,
 _LOTAU5, _LODEV5, _AFTAU5, _AFDEV5, _LASTOUT5, _IDEL) = range(30)


@njit(cache=True, error_model="numpy")
def metrics_init(MS, k0, ref):
    """Prepare the streaming metrics of 6 loops: start index k0 (-1: not measured), ref."""
    for c in range(6):
        for j in range(N_MS):
            MS[c, j] = 0.0
        MS[c, _A] = 1.0 if k0[c] >= 0 else 0.0
        MS[c, _K0] = k0[c]
        MS[c, _REF] = ref[c]
        MS[c, _T10] = np.nan
        MS[c, _T50] = np.nan
        MS[c, _T90] = np.nan
        MS[c, _MAXS] = -np.inf
        MS[c, _LOTAU] = np.nan
        MS[c, _AFTAU] = np.nan
        MS[c, _LOTAU5] = np.nan
        MS[c, _AFTAU5] = np.nan


@njit(cache=True, error_model="numpy")
def _crossing(MS, c, s, tau, level, slot):
    if math.isnan(MS[c, slot]) and s >= level:
        if tau == 0.0:
            MS[c, slot] = 0.0
        else:
            s0 = MS[c, _PS]
            frac = (level - s0) / (s - s0) if s != s0 else 1.0
            MS[c, slot] = MS[c, _PTAU] + frac * (tau - MS[c, _PTAU])


@njit(cache=True, error_model="numpy")
def metrics_update(MS, k, dt, x):
    """Fold sample ``k`` (time ``k dt``, state ``x``) into the streaming metrics.

    The same definitions as :func:`quadlab.metrics.step_metrics` on the samples from
    ``k0`` on (trapezoidal integrals, interpolated crossings, last exit from the band).
    """
    for c in range(6):
        if MS[c, _A] == 0.0 or k < MS[c, _K0]:
            continue
        y = x[LOOP_COLS[c][0]]
        k0 = int(MS[c, _K0])
        tau = k * dt - k0 * dt
        ref = MS[c, _REF]
        if k == k0:
            MS[c, _INI] = y
            MS[c, _DEL] = ref - y
            MS[c, _IDEL] = 1.0 / (ref - y) if ref != y else 0.0
        e = ref - y
        ae = abs(e)
        if k > k0:
            h = tau - MS[c, _PTAU]
            MS[c, _IAE] += 0.5 * h * (MS[c, _PE] + ae)
            MS[c, _ISE] += 0.5 * h * (MS[c, _PE2] + e * e)
            MS[c, _ITAE] += 0.5 * h * (MS[c, _PTE] + tau * ae)
        MS[c, _PE] = ae
        MS[c, _PE2] = e * e
        MS[c, _PTE] = tau * ae
        MS[c, _LASTE] = e
        delta = MS[c, _DEL]
        if delta != 0.0:
            s = (y - MS[c, _INI]) * MS[c, _IDEL]
            _crossing(MS, c, s, tau, 0.1, _T10)
            _crossing(MS, c, s, tau, 0.5, _T50)
            _crossing(MS, c, s, tau, 0.9, _T90)
            if s > MS[c, _MAXS]:
                MS[c, _MAXS] = s
                MS[c, _TMAX] = tau
            dev = abs(s - 1.0)
            # settling: the last exit from the 2 % and 5 % bands, and the sample after it
            if MS[c, _LASTOUT] == 1.0:
                MS[c, _AFTAU] = tau
                MS[c, _AFDEV] = dev
            MS[c, _LASTOUT] = 0.0
            if dev > 0.02:
                MS[c, _LOTAU] = tau
                MS[c, _LODEV] = dev
                MS[c, _LASTOUT] = 1.0
            if MS[c, _LASTOUT5] == 1.0:
                MS[c, _AFTAU5] = tau
                MS[c, _AFDEV5] = dev
            MS[c, _LASTOUT5] = 0.0
            if dev > 0.05:
                MS[c, _LOTAU5] = tau
                MS[c, _LODEV5] = dev
                MS[c, _LASTOUT5] = 1.0
            MS[c, _PS] = s
        MS[c, _PTAU] = tau


@njit(cache=True, error_model="numpy")
def metrics_final(MS, c, out):
    """The 10 metrics of loop ``c`` into ``out`` (NaN where undefined)."""
    nan = np.nan
    if MS[c, _A] == 0.0:
        for j in range(N_MET):
            out[j] = nan
        return
    out[7] = MS[c, _IAE]
    out[8] = MS[c, _ISE]
    out[9] = MS[c, _ITAE]
    out[6] = MS[c, _LASTE]
    if MS[c, _DEL] == 0.0:
        for j in range(6):
            out[j] = nan
        return
    t10, t90 = MS[c, _T10], MS[c, _T90]
    out[0] = t90 - t10 if not (math.isnan(t10) or math.isnan(t90)) else nan
    out[1] = max(0.0, MS[c, _MAXS] - 1.0) * 100.0
    if MS[c, _LASTOUT] == 1.0:
        out[2] = nan
    elif math.isnan(MS[c, _LOTAU]):
        out[2] = 0.0
    else:
        d0, d1 = MS[c, _LODEV], MS[c, _AFDEV]
        frac = (d0 - 0.02) / (d0 - d1) if d0 != d1 else 1.0
        out[2] = MS[c, _LOTAU] + frac * (MS[c, _AFTAU] - MS[c, _LOTAU])
    if MS[c, _LASTOUT5] == 1.0:
        out[3] = nan
    elif math.isnan(MS[c, _LOTAU5]):
        out[3] = 0.0
    else:
        d0, d1 = MS[c, _LODEV5], MS[c, _AFDEV5]
        frac = (d0 - 0.05) / (d0 - d1) if d0 != d1 else 1.0
        out[3] = MS[c, _LOTAU5] + frac * (MS[c, _AFTAU5] - MS[c, _LOTAU5])
    out[4] = MS[c, _T50]
    out[5] = MS[c, _TMAX]


# ----------------------------------------------------------------- the member loop
@njit(cache=True, error_model="numpy")
def _record(REC, k, dt, x, u_app, u_cmd, w, sat, ref6):
    REC[k, C_T] = k * dt
    for i in range(12):
        REC[k, C_X + i] = x[i]
    for i in range(4):
        REC[k, C_UA + i] = u_app[i]
        REC[k, C_UC + i] = u_cmd[i]
        REC[k, C_W + i] = w[i]
        REC[k, C_S + i] = sat[i]
    for i in range(6):
        REC[k, C_R + i] = ref6[i]


@njit(cache=True, error_model="numpy")
def _applied(rotors, M, w_state, u_cmd, u_app):
    """The input the model sees: ``M w^2`` of the rotors, or the command itself."""
    if rotors:
        for i in range(4):
            u_app[i] = 0.0
        for r in range(4):
            wk = w_state[r]
            for i in range(4):
                u_app[i] += M[i, r] * wk * wk
    else:
        for i in range(4):
            u_app[i] = u_cmd[i]


@njit(cache=True, error_model="numpy", inline="always")
def run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd, w_state, ref6, sat,
                 k0, REC, record, MS, stats, bounds, u_app, scratch, fext, rec_every=1):
    """Integrate ``n_sub`` physics steps from step index ``k0``.

    Every ``rec_every``-th step is recorded in ``REC`` (row ``k // rec_every``, if
    ``record``), and each step is folded into the streaming
    metrics ``MS`` (if it has rows); ``stats`` accumulates saturated steps
    and peak |U|. Returns ``(status, k)`` with ``k`` the last valid step index.
    """
    rotors = act[0] == 1.0
    lag = rotors and act[3] > 0.0
    jr_sigma = p[11] * p[6]  # Jr (0: no gyroscopic torque) times the thrust direction
    decay = math.exp(-dt / act[3]) if lag else 0.0
    if rotors and not lag:  # ideal motors follow their command at once
        for i in range(4):
            w_state[i] = w_cmd[i]
    do_metrics = MS.shape[0] > 0
    any_sat = 0.0
    for i in range(4):
        if sat[i] != 0:
            any_sat = 1.0
    _applied(rotors, M, w_state, u_cmd, u_app)  # constant over the interval unless lagging
    for j in range(n_sub):
        k = k0 + j
        if lag:
            _applied(rotors, M, w_state, u_cmd, u_app)
        if jr_sigma != 0.0:
            omega_r = 0.0
            for r in range(4):
                omega_r += _SPIN[r] * (w_state[r] if rotors else w_cmd[r])
            fext[X_GYRO] = jr_sigma * omega_r
        if record and k % rec_every == 0:
            _record(REC, k // rec_every, dt * rec_every, x, u_app, u_cmd,
                    w_state if rotors else w_cmd, sat, ref6)
        if do_metrics:
            metrics_update(MS, k, dt, x)
        stats[0] += any_sat
        if integrate_step(x, u_app, p, dt, method, model, fext) < 1e-3:
            return GIMBAL, k
        if lag:
            for i in range(4):
                w_state[i] = w_cmd[i] + (w_state[i] - w_cmd[i]) * decay
        status = _check(x, bounds)
        if status != OK:
            return status, k
    return OK, k0 + n_sub - 1


@njit(cache=True, error_model="numpy")
def eval_ref(t, ref0, ref_t, ref_v, ref_n, out):
    """The piecewise-constant references at time ``t`` (a step at ``t_s`` holds from
    the first instant ``t >= t_s - 1e-9``).
    """
    tt = t + 1e-9
    for c in range(6):
        # binary search for the last step time <= t (times are sorted; equal times: last wins)
        lo = 0
        hi = ref_n[c]
        while lo < hi:
            mid = (lo + hi) // 2
            if ref_t[c, mid] <= tt:
                lo = mid + 1
            else:
                hi = mid
        out[c] = ref_v[c, lo - 1] if lo > 0 else ref0[c]


@njit(cache=True, error_model="numpy")
def eval_refs(n_ctrl, h, ref0, ref_t, ref_v, ref_n, out):
    """References at every control instant ``i h`` into ``out`` (n_ctrl x 6)."""
    for i in range(n_ctrl):
        eval_ref(i * h, ref0, ref_t, ref_v, ref_n, out[i])


@njit(cache=True, error_model="numpy")
def force_at(t, gust, out):
    """Force steps: ``gust`` rows [t, Fx, Fy, Fz]; the last row with time <= t holds."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for j in range(gust.shape[0]):
        if t + 1e-9 >= gust[j, 0]:
            out[0] = gust[j, 1]
            out[1] = gust[j, 2]
            out[2] = gust[j, 3]


@njit(cache=True, error_model="numpy")
def run_member(x0, p_nominal, dt, n_sub, n_ctrl, method, model, act, M, Minv, w0, ref0, ref_t,
               ref_v, ref_n, cp, active, opts, bounds, env, gust, sensor, seed, k0m, refm,
               REC, record, summary, rec_every=1):
    """One closed-loop run with the built-in cascade. Returns ``(status, k)``.

    ``REC`` receives the samples when ``record`` is true; ``summary`` (length
    ``N_SUMMARY``) receives the status, the end time, the saturation fraction, the peak
    |commands|, the final state and the streaming step metrics of the 6 loops (start
    indices ``k0m``, -1 for none; final references ``refm``), when it is not empty.
    """
    x = x0.copy()
    p = p_nominal.copy()
    cstate = np.zeros((6, 3))
    w_state = w0.copy()
    w_cmd = w0.copy()
    sat = np.zeros(4, dtype=np.int64)
    u_cmd = np.zeros(4)
    u_new = np.zeros(4)
    u_app = np.zeros(4)
    ref = np.zeros(6)
    ref6 = np.zeros(6)
    att = np.zeros(2)
    scratch = np.empty((5, 12))
    fext = np.zeros(N_EXT)
    fsteps = np.zeros(3)
    fext[X_CLIN] = env[E_CLIN]
    fext[X_CQUAD] = env[E_CQUAD]
    fturb = np.zeros(3)
    xm = np.zeros(12)
    stats = np.zeros(1)
    peak = np.zeros(4)
    do_summary = summary.shape[0] > 0
    MS = np.zeros((6 if do_summary else 0, N_MS))
    if do_summary:
        metrics_init(MS, k0m, refm)
    rng = np.zeros(1, dtype=np.uint64)
    rng_seed(rng, seed)
    if env[E_GYRO] == 0.0:
        p[11] = 0.0  # the rotor gyroscopic torque is off unless asked for
    delay = int(env[E_DELAY])
    hist = np.zeros((delay + 1, 4))
    hover = np.array([opts[2] * opts[3], 0.0, 0.0, 0.0])  # the controller's own m g
    for r in range(delay + 1):
        for i in range(4):
            hist[r, i] = hover[i]
    h = n_sub * dt
    a_turb = math.exp(-h / env[E_TURB_TAU]) if env[E_TURB_TAU] > 0.0 else 0.0
    b_turb = env[E_TURB_STD] * math.sqrt(1.0 - a_turb * a_turb)
    sigma = p[6]
    status = OK
    k = 0
    for i in range(n_ctrl):
        t = i * h
        eval_ref(t, ref0, ref_t, ref_v, ref_n, ref)
        # environment
        force_at(t, gust, fsteps)
        if env[E_TURB_STD] > 0.0:
            for a in range(3):
                fturb[a] = a_turb * fturb[a] + b_turb * rng_normal(rng)
        for a in range(3):
            fext[a] = fsteps[a] + fturb[a]
        # wind: constant plus a 1-cosine gust
        g = 0.0
        if env[E_GUST_T] > 0.0 and env[E_GUST_T0] <= t <= env[E_GUST_T0] + env[E_GUST_T]:
            g = 0.5 * (1.0 - math.cos(2.0 * math.pi * (t - env[E_GUST_T0]) / env[E_GUST_T]))
        fext[X_WX] = env[E_WX] + g * env[E_GUST_X]
        fext[X_WY] = env[E_WY] + g * env[E_GUST_Y]
        fext[X_WZ] = env[E_WZ] + g * env[E_GUST_Z]
        if env[E_PAY_DM] != 0.0 and t + 1e-9 >= env[E_PAY_T]:
            p[0] = p_nominal[0] + env[E_PAY_DM]
            p[7] = 1.0 / p[0]
        # measurement
        if env[E_SENSOR] != 0.0:
            for j in range(12):
                xm[j] = x[j] + sensor[1, j] + sensor[0, j] * rng_normal(rng)
        else:
            for j in range(12):
                xm[j] = x[j]
        cascade_step(xm, ref, cp, active, opts, cstate, opts[2], opts[3], sigma, u_new, att)
        # control delay: the command computed d samples ago
        slot = i % (delay + 1)
        for j in range(4):
            hist[slot, j] = u_new[j]
        old = (i + 1) % (delay + 1) if delay > 0 else slot
        if delay > 0 and i < delay:
            for j in range(4):
                u_cmd[j] = hover[j]
        else:
            for j in range(4):
                u_cmd[j] = hist[old, j]
        for c in range(6):
            ref6[c] = ref[c]
        ref6[3] = att[0]
        ref6[4] = att[1]
        for j in range(4):
            if abs(u_cmd[j]) > peak[j]:
                peak[j] = abs(u_cmd[j])
        rotor_command_core(u_cmd, Minv, act[1], act[2], w_cmd, sat, act[0] == 1.0)
        status, k = run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd, w_state,
                                 ref6, sat, i * n_sub, REC, record, MS, stats, bounds,
                                 u_app, scratch, fext, rec_every)
        if status != OK:
            break
    if status == OK:
        k = n_ctrl * n_sub
        if record and k % rec_every == 0:
            _record(REC, k // rec_every, dt * rec_every, x, u_app, u_cmd,
                    w_state if act[0] == 1.0 else w_cmd, sat, ref6)
        if do_summary:
            metrics_update(MS, k, dt, x)
    if do_summary:
        summary[S_STATUS] = status
        summary[S_TEND] = k * dt
        summary[S_SAT] = stats[0] / (k + 1)
        for j in range(4):
            summary[S_PEAK + j] = peak[j]
        for j in range(12):
            summary[S_XF + j] = x[j]
        row = np.zeros(N_MET)
        for c in range(6):
            metrics_final(MS, c, row)
            for j in range(N_MET):
                summary[S_MET + c * N_MET + j] = row[j]
    return status, k


@njit(cache=True, error_model="numpy")
def run_single(x0, p, dt, n_sub, n_ctrl, method, model, act, M, Minv, w0, ref0, ref_t, ref_v,
               ref_n, cp, active, opts, bounds, env, gust, sensor, seed, REC):
    """A single recorded run (no streaming metrics)."""
    k0m = np.full(6, -1.0)
    refm = np.zeros(6)
    return run_member(x0, p, dt, n_sub, n_ctrl, method, model, act, M, Minv, w0, ref0, ref_t,
                      ref_v, ref_n, cp, active, opts, bounds, env, gust, sensor, seed, k0m,
                      refm, REC, True, np.zeros(0))


@njit(cache=True, error_model="numpy", parallel=True)
def run_batch(X0, P, dt, n_sub, n_ctrl, method, model, ACT, MM, MMinv, W0, REF0, REF_T, REF_V,
              REF_N, CP, active, OPTS, bounds, ENV, GUST, SENSOR, SEEDS, K0M, REFM, RECS,
              record, SUMMARY, rec_every):
    """Members ``0..N-1`` in parallel; each row of every input array is one member.

    ``RECS`` is (N, n, 35) when ``record`` else (N, 0, 35) (or any shape; unused);
    ``SUMMARY`` is (N, N_SUMMARY).
    """
    n = X0.shape[0]
    for b in prange(n):
        run_member(X0[b], P[b], dt, n_sub, n_ctrl, method, model, ACT[b], MM[b], MMinv[b],
                   W0[b], REF0[b], REF_T[b], REF_V[b], REF_N[b], CP[b], active, OPTS[b], bounds,
                   ENV[b], GUST[b], SENSOR[b], SEEDS[b], K0M[b], REFM[b],
                   RECS[b] if record else RECS[0], record, SUMMARY[b], rec_every)


@njit(cache=True, error_model="numpy")
def python_interval(x, u_new, p, dt, n_sub, method, model, act, M, Minv, w_cmd, w_state, ref6,
                    sat, k0, REC, bounds, u_app, scratch, u_cmd, fext):
    """One control interval for a Python controller: rotor commands, then the physics."""
    for i in range(4):
        u_cmd[i] = u_new[i]
    rotor_command_core(u_cmd, Minv, act[1], act[2], w_cmd, sat, act[0] == 1.0)
    return run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd, w_state, ref6,
                        sat, k0, REC, True, np.zeros((0, N_MS)), np.zeros(1), bounds, u_app,
                        scratch, fext)


@njit(cache=True, error_model="numpy")
def record_final(REC, k, dt, x, u_app, u_cmd, w, sat, ref6):
    """Write the last sample of a Python-controller run."""
    _record(REC, k, dt, x, u_app, u_cmd, w, sat, ref6)
