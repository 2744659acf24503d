"""The sensor models of the compiled engine (numba): IMU, barometer, magnetometer, GPS.

One law per sensor, used by the closed loop (:mod:`.loop`, through :mod:`.estimator`) and
by the Python per-sample API (:mod:`quadlab.sensors`): the kernels take the true
quantities (body rates, world specific force, position, velocity, attitude), the packed
parameters ``EP`` (one row per member, offsets ``EP_*`` below, packed by
:func:`pack_estimation`) and a sensor state ``SX`` (the bias random walks and the
barometer's drift), and draw their noise from their own xorshift64* generator (seeded per
member, separate from the environment's, so that the true flight is unchanged by them).

Units: SI (rad/s, m/s^2, m, m/s); the magnetic field in microtesla. Noise *densities* are
per square root of hertz: a sample at rate ``f`` has the standard deviation ``N sqrt(f)``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ..errors import InputError

if TYPE_CHECKING:  # annotations only
    from ..sensors import Sensors

# ------------------------------------------------------------------ packed parameters
(EP_TYPE, EP_IMU_EVERY, EP_IMU_DT, EP_G_ND, EP_A_ND, EP_G_RW, EP_A_RW) = range(7)
EP_G_BIAS, EP_A_BIAS, EP_G_SCALE, EP_A_SCALE = 7, 10, 13, 16
(EP_G_RANGE, EP_A_RANGE, EP_HAS_GPS, EP_GPS_EVERY, EP_GPS_POS, EP_GPS_VEL, EP_GPS_LAG,
 EP_GPS_LAG_S, EP_HAS_BARO, EP_BARO_EVERY, EP_BARO_STD, EP_BARO_DRIFT, EP_BARO_H0,
 EP_HAS_MAG, EP_MAG_EVERY, EP_MAG_STD) = range(19, 35)
EP_MAG_FIELD, EP_MAG_HARD = 35, 38
(EP_SIGMA, EP_G) = 41, 42
EP_ATT_ERR = 43
(EP_P0_POS, EP_P0_VEL, EP_P0_ATT, EP_P0_BG, EP_P0_BA, EP_CONV_T, EP_KP, EP_KI, EP_KPOS,
 EP_H, EP_SEED) = range(46, 57)
#: sensor faults (:class:`quadlab.faults.SensorFault`, appended): their count, then
#: ``SF_SLOTS`` slots of ``SF_N`` entries (an "imu" fault takes a gyro and an accel slot)
EP_NSF, EP_SF = 57, 58
SF_SENSOR, SF_KIND, SF_START, SF_END, SF_VAL = 0, 1, 2, 3, 4
SF_N, SF_SLOTS = 7, 8
#: the ground (appended): present (1/0) and its height along the world up axis (m), for the
#: contact force in the accelerometer (:func:`contact_specific_force`)
EP_GROUND = EP_SF + SF_N * SF_SLOTS
EP_GROUND_H = EP_GROUND + 1
#: the output filter's decay per control period, ``exp(-h / output_tau)`` (0: off; appended)
EP_OUT_DECAY = EP_GROUND_H + 1
N_EP = EP_OUT_DECAY + 1
#: fault sensor and kind codes (SF_SENSOR, SF_KIND)
SF_GPS, SF_BARO, SF_MAG, SF_GYRO, SF_ACCEL = 0, 1, 2, 3, 4
SF_DROPOUT, SF_BIAS, SF_STUCK, SF_NOISE = 0, 1, 2, 3

#: estimator kinds (EP_TYPE)
EST_TRUTH, EST_COMPLEMENTARY, EST_EKF = 0, 1, 2

# ------------------------------------------------------------------ sensor state SX
#: gyro and accelerometer bias random walks (3 + 3), barometer drift, the last sample of the
#: IMU (gyro 3, accelerometer 3), the GPS (6), the barometer and the magnetometer (3), faults
#: applied (what a stuck sensor repeats)
SX_BG, SX_BA, SX_DRIFT, SX_GYRO, SX_ACC = 0, 3, 6, 7, 10
SX_GPS, SX_BARO, SX_MAG = 13, 19, 20
N_SX = 23

#: the International Standard Atmosphere's troposphere (ISO 2533)
ISA_P0 = 101325.0      # Pa, sea level
ISA_T0 = 288.15        # K
ISA_L = 0.0065         # K/m, lapse rate
ISA_EXP = 5.255877     # g M / (R L)


@njit(cache=True, error_model="numpy", _nrt=False)
def sn_uniform(rng, ln):
    """A uniform number in (0, 1] from lane ``ln``'s xorshift64* state ``rng[ln]``."""
    x = rng[ln]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[ln] = x
    r = x * np.uint64(0x2545F4914F6CDD1D)
    return (float(r >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)


@njit(cache=True, error_model="numpy", _nrt=False)
def sn_normal2(rng, ln):
    """Two independent standard normal numbers (Marsaglia's polar method: one logarithm and
    one square root per pair, no trigonometry; 1.27 pairs of uniforms on average).
    """
    while True:
        u = 2.0 * sn_uniform(rng, ln) - 1.0
        v = 2.0 * sn_uniform(rng, ln) - 1.0
        s = u * u + v * v
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            return u * f, v * f


@njit(cache=True, error_model="numpy")
def sn_seed(rng, ln, seed):
    """Seed lane ``ln``'s sensor generator from any int (splitmix64, never zero)."""
    z = np.uint64(seed) ^ np.uint64(0x5E5A5E5A12345678)
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    if z == np.uint64(0):
        z = np.uint64(0x2545F4914F6CDD1D)
    rng[ln] = z


@njit(cache=True, error_model="numpy", _nrt=False)
def _sat(x, lim):
    return lim if x > lim else (-lim if x < -lim else x)


@njit(cache=True, error_model="numpy", _nrt=False)
def imu_sample(EP, b, SX, ln, rng, w0, w1, w2, f0, f1, f2, out, o, kg, ka):
    """One IMU sample of lane ``ln`` (member row ``b`` of ``EP``) into ``out[o:o+6]`` (gyro,
    accelerometer, body frame):
    ``y = sat((1 + s) x + b_const + b_walk + N sqrt(rate) n)`` of the true body rates ``w``
    and the true specific force ``f`` (body, m/s^2: the acceleration minus gravity), the
    noise densities times ``kg`` and ``ka`` (a noise fault; 1: none).
    """
    sd_g = kg * EP[b, EP_G_ND] / math.sqrt(EP[b, EP_IMU_DT])
    sd_a = ka * EP[b, EP_A_ND] / math.sqrt(EP[b, EP_IMU_DT])
    n0, n1 = sn_normal2(rng, ln)
    n2, n3 = sn_normal2(rng, ln)
    n4, n5 = sn_normal2(rng, ln)
    gr, ar = EP[b, EP_G_RANGE], EP[b, EP_A_RANGE]
    w = (w0, w1, w2)
    f = (f0, f1, f2)
    ng = (n0, n1, n2)
    na = (n3, n4, n5)
    for a in range(3):
        g = ((1.0 + EP[b, EP_G_SCALE + a]) * w[a] + EP[b, EP_G_BIAS + a] + SX[ln, SX_BG + a]
             + sd_g * ng[a])
        y = ((1.0 + EP[b, EP_A_SCALE + a]) * f[a] + EP[b, EP_A_BIAS + a] + SX[ln, SX_BA + a]
             + sd_a * na[a])
        out[o + a] = _sat(g, gr)
        out[o + 3 + a] = _sat(y, ar)


@njit(cache=True, error_model="numpy", _nrt=False)
def contact_specific_force(EP, b, a0, a1, a2, sg, up, still):
    """The specific force (world frame, m/s^2) the accelerometer of member row ``b`` reads:
    the plant's acceleration ``a`` minus gravity ``-sg e3`` (``sg = sigma g``), the ground's
    contact force included. Resting on the ground (``EP_GROUND``: at or below its height
    ``EP_GROUND_H`` along the up axis, ``up``; at rest, ``still``: velocity and body rates
    zero; ``a`` not lifting it, ``sigma a_z <= 0``) the contact holds the vehicle (rigid,
    without sliding, as the plant's contact): ``a = 0``, the reading ``+g`` up. Off the
    ground the acceleration itself, so the reading at lift-off is continuous with
    ``thrust / m``.
    """
    if (EP[b, EP_GROUND] != 0.0 and still and up <= EP[b, EP_GROUND_H] + 1e-9
            and EP[b, EP_SIGMA] * a2 <= 0.0):
        return 0.0, 0.0, sg
    return a0, a1, a2 + sg


@njit(cache=True, error_model="numpy", _nrt=False)
def sensor_walk(EP, b, SX, ln, rng, h):
    """Advance the bias random walks (IMU) and the barometer's drift by ``h`` seconds:
    ``b <- b + K sqrt(h) n`` (the exact increment of a Wiener process over ``h``).
    """
    sh = math.sqrt(h)
    if EP[b, EP_G_RW] > 0.0 or EP[b, EP_A_RW] > 0.0:
        n0, n1 = sn_normal2(rng, ln)
        n2, n3 = sn_normal2(rng, ln)
        n4, n5 = sn_normal2(rng, ln)
        ng = (n0, n1, n2)
        na = (n3, n4, n5)
        for a in range(3):
            SX[ln, SX_BG + a] += EP[b, EP_G_RW] * sh * ng[a]
            SX[ln, SX_BA + a] += EP[b, EP_A_RW] * sh * na[a]
    if EP[b, EP_HAS_BARO] != 0.0 and EP[b, EP_BARO_DRIFT] > 0.0:
        n0, _ = sn_normal2(rng, ln)
        SX[ln, SX_DRIFT] += EP[b, EP_BARO_DRIFT] * sh * n0


@njit(cache=True, error_model="numpy", _nrt=False)
def isa_pressure(alt):
    """ISA static pressure (Pa) at the geopotential altitude ``alt`` (m above sea level)."""
    return ISA_P0 * (1.0 - ISA_L * alt / ISA_T0) ** ISA_EXP


@njit(cache=True, error_model="numpy", _nrt=False)
def isa_altitude(p):
    """ISA pressure altitude (m) of the static pressure ``p`` (Pa): the inverse law."""
    return ISA_T0 / ISA_L * (1.0 - (p / ISA_P0) ** (1.0 / ISA_EXP))


@njit(cache=True, error_model="numpy", _nrt=False)
def baro_sample(EP, b, SX, ln, rng, up, kn):
    """A barometer's altitude (m above the ground altitude ``EP_BARO_H0``, along the world up
    axis) of the true height ``up``: the ISA pressure at ``h0 + up`` read back as a
    pressure altitude, plus the drift and white noise (times ``kn``).
    """
    p = isa_pressure(EP[b, EP_BARO_H0] + up)
    n0, _ = sn_normal2(rng, ln)
    return (isa_altitude(p) - EP[b, EP_BARO_H0] + SX[ln, SX_DRIFT]
            + kn * EP[b, EP_BARO_STD] * n0)


@njit(cache=True, error_model="numpy", _nrt=False)
def mag_sample(EP, b, ln, rng, q0, q1, q2, q3, out, o, kn):
    """A magnetometer's field (body frame, microtesla) into ``out[o:o+3]``: the earth field
    ``EP_MAG_FIELD`` (world) rotated into the body by the unit quaternion ``q``
    (``m_b = R^T m_w``), plus the hard-iron bias and white noise (times ``kn``).
    """
    mx, my, mz = EP[b, EP_MAG_FIELD], EP[b, EP_MAG_FIELD + 1], EP[b, EP_MAG_FIELD + 2]
    r = rot_t(q0, q1, q2, q3, mx, my, mz)
    n0, n1 = sn_normal2(rng, ln)
    n2, _ = sn_normal2(rng, ln)
    n = (n0, n1, n2)
    for a in range(3):
        out[o + a] = r[a] + EP[b, EP_MAG_HARD + a] + kn * EP[b, EP_MAG_STD] * n[a]


@njit(cache=True, error_model="numpy", _nrt=False)
def gps_sample(EP, b, ln, rng, pos, vel, out, o, kn):
    """A GPS fix into ``out[o:o+6]``: position (m) and velocity (m/s), world frame, of the
    true ``pos`` and ``vel`` (those of ``latency`` seconds ago: the caller's), plus white noise
    (times ``kn``).
    """
    n0, n1 = sn_normal2(rng, ln)
    n2, n3 = sn_normal2(rng, ln)
    n4, n5 = sn_normal2(rng, ln)
    n = (n0, n1, n2, n3, n4, n5)
    for a in range(3):
        out[o + a] = pos[a] + kn * EP[b, EP_GPS_POS] * n[a]
        out[o + 3 + a] = vel[a] + kn * EP[b, EP_GPS_VEL] * n[3 + a]


@njit(cache=True, error_model="numpy", inline="always")
def rot(q0, q1, q2, q3, x, y, z):
    """``R(q) v`` (body to world) of the unit quaternion ``q = [w, x, y, z]``."""
    return ((1.0 - 2.0 * (q2 * q2 + q3 * q3)) * x + 2.0 * (q1 * q2 - q0 * q3) * y
            + 2.0 * (q1 * q3 + q0 * q2) * z,
            2.0 * (q1 * q2 + q0 * q3) * x + (1.0 - 2.0 * (q1 * q1 + q3 * q3)) * y
            + 2.0 * (q2 * q3 - q0 * q1) * z,
            2.0 * (q1 * q3 - q0 * q2) * x + 2.0 * (q2 * q3 + q0 * q1) * y
            + (1.0 - 2.0 * (q1 * q1 + q2 * q2)) * z)


@njit(cache=True, error_model="numpy", inline="always")
def rot_t(q0, q1, q2, q3, x, y, z):
    """``R(q)^T v`` (world to body)."""
    return rot(q0, -q1, -q2, -q3, x, y, z)


@njit(cache=True, error_model="numpy")
def imu_series(EP, b, seed, n, w, f, out):
    """``n`` IMU samples (rows of ``out``, n x 6) of constant true rates ``w`` and specific
    force ``f`` (body), with the bias walks stepped at every sample: the Allan-deviation
    check of the one IMU law (:func:`imu_sample`, :func:`sensor_walk`).
    """
    rng = np.zeros(1, dtype=np.uint64)
    sn_seed(rng, 0, seed)
    SX = np.zeros((1, N_SX))
    flat = out.reshape(n * 6)
    for k in range(n):
        sensor_walk(EP, b, SX, 0, rng, EP[b, EP_IMU_DT])
        imu_sample(EP, b, SX, 0, rng, w[0], w[1], w[2], f[0], f[1], f[2], flat, 6 * k, 1.0,
                   1.0)


@njit(cache=True, error_model="numpy", _nrt=False)
def sf_state(EP, b, sensor, t):
    """The faults of sensor ``sensor`` (``SF_GPS`` ...) of member row ``b`` at time ``t``
    (``start <= t < end``): ``(dropout, stuck, noise multiplier, bias 0, 1, 2)``; several
    faults combine (biases add, multipliers multiply).
    """
    drop = False
    stuck = False
    kn = 1.0
    b0 = b1 = b2 = 0.0
    for j in range(int(EP[b, EP_NSF])):
        o = EP_SF + j * SF_N
        if (EP[b, o + SF_SENSOR] != sensor or t + 1e-9 < EP[b, o + SF_START]
                or t + 1e-9 >= EP[b, o + SF_END]):
            continue
        kind = EP[b, o + SF_KIND]
        if kind == SF_DROPOUT:
            drop = True
        elif kind == SF_STUCK:
            stuck = True
        elif kind == SF_NOISE:
            kn *= EP[b, o + SF_VAL]
        else:
            b0 += EP[b, o + SF_VAL]
            b1 += EP[b, o + SF_VAL + 1]
            b2 += EP[b, o + SF_VAL + 2]
    return drop, stuck, kn, b0, b1, b2


@njit(cache=True, error_model="numpy", _nrt=False)
def sf_apply(SX, ln, hold, stuck, b0, b1, b2, out, o, n):
    """A sample ``out[o:o+n]`` under its faults: the bias added (to each axis; of a 6-wide GPS
    fix, to the position), then, when ``stuck``, replaced by the held sample
    ``SX[ln, hold:hold+n]``; else held.
    """
    bias = (b0, b1, b2)
    for a in range(n if n < 3 else 3):
        out[o + a] += bias[a]
    for a in range(n):
        if stuck:
            out[o + a] = SX[ln, hold + a]
        else:
            SX[ln, hold + a] = out[o + a]


_SENSOR_CODE = {"gps": SF_GPS, "baro": SF_BARO, "mag": SF_MAG, "gyro": SF_GYRO,
                "accel": SF_ACCEL}
_KIND_CODE = {"dropout": SF_DROPOUT, "bias": SF_BIAS, "stuck": SF_STUCK, "noise": SF_NOISE}


def pack_sensor_faults(ep, faults):
    """The sensor faults (:class:`quadlab.faults.SensorFault`) into the packed row ``ep``."""
    j = 0
    for f in faults:
        for part in f.parts():
            o = EP_SF + j * SF_N
            ep[o + SF_SENSOR], ep[o + SF_KIND] = _SENSOR_CODE[part], _KIND_CODE[f.kind]
            ep[o + SF_START], ep[o + SF_END] = f.start, f.end
            if f.kind == "noise":
                ep[o + SF_VAL] = f.value
            else:
                ep[o + SF_VAL:o + SF_VAL + 3] = f.bias()
            j += 1
    ep[EP_NSF] = j


def _every(rate: float, base: float, key: str, what: str) -> int:
    """``base / rate`` as an integer, or an InputError naming ``key``."""
    n = base / rate
    if n < 1.0 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
        raise InputError(f"{key} = {rate:g} Hz must divide the {what} ({base:g} Hz)")
    return int(round(n))


def sample_periods(sensors: Sensors, physics_hz: float, control_hz: float) -> dict[str, int]:
    """The IMU's period in physics steps and the aiding sensors' in control periods; a rate
    that does not divide the physics rate (or, for the IMU, whose period does not divide the
    control period; for GPS, barometer and magnetometer, the control rate) is an
    InputError naming the key.
    """
    out = {}
    n_sub = int(round(physics_hz / control_hz))
    if sensors.imu is not None:
        e = _every(sensors.imu.rate_hz, physics_hz, "sensors.imu.rate_hz", "physics rate")
        if n_sub % e:
            raise InputError(f"sensors.imu.rate_hz = {sensors.imu.rate_hz:g} Hz: its period "
                             f"must divide the control period ({control_hz:g} Hz)")
        out["imu"] = e
    for name in ("gps", "baro", "mag"):
        s = getattr(sensors, name)
        if s is not None:
            key = f"sensors.{name}.rate_hz"
            _every(s.rate_hz, physics_hz, key, "physics rate")
            out[name] = _every(s.rate_hz, control_hz, key, "control rate (the aiding sensors "
                               "sample at the control instants)")
    if sensors.gps is not None:
        lag = sensors.gps.latency * control_hz
        if abs(lag - round(lag)) > 1e-6 or round(lag) > 63:
            raise InputError(f"sensors.gps.latency = {sensors.gps.latency:g} s must be a whole "
                             f"number of control periods (1/{control_hz:g} s), at most 63")
        out["gps_lag"] = int(round(lag))
    return out


def pack_estimation(sensors, estimator, frame, physics_hz, control_hz, g, ground_height=None):
    """The packed row (``N_EP``) of a :class:`quadlab.sensors.Sensors` and a
    :class:`quadlab.estimation.Estimator` (or None: the truth), for ``frame``, the rates and
    the ground (its height along the world up axis, m; None: none); the sample periods are
    checked (:func:`quadlab.sensors.sample_periods`).
    """
    ep = np.zeros(N_EP)
    if ground_height is not None:
        ep[EP_GROUND], ep[EP_GROUND_H] = 1.0, ground_height
    per = sample_periods(sensors, physics_hz, control_hz)
    sigma = -1.0 if frame == "NED" else 1.0
    ep[EP_SIGMA], ep[EP_G], ep[EP_H] = sigma, g, 1.0 / control_hz
    ep[EP_SEED] = sensors.seed
    imu = sensors.imu
    if imu is not None:
        ep[EP_IMU_EVERY] = per["imu"]
        ep[EP_IMU_DT] = per["imu"] / physics_hz
        ep[EP_G_ND], ep[EP_A_ND] = imu.gyro_noise, imu.accel_noise
        ep[EP_G_RW], ep[EP_A_RW] = imu.gyro_bias_walk, imu.accel_bias_walk
        ep[EP_G_BIAS:EP_G_BIAS + 3] = imu.gyro_bias
        ep[EP_A_BIAS:EP_A_BIAS + 3] = imu.accel_bias
        ep[EP_G_SCALE:EP_G_SCALE + 3] = imu.gyro_scale
        ep[EP_A_SCALE:EP_A_SCALE + 3] = imu.accel_scale
        ep[EP_G_RANGE], ep[EP_A_RANGE] = imu.gyro_range, imu.accel_range
    if sensors.gps is not None:
        ep[EP_HAS_GPS], ep[EP_GPS_EVERY] = 1.0, per["gps"]
        ep[EP_GPS_POS], ep[EP_GPS_VEL] = sensors.gps.position_std, sensors.gps.velocity_std
        ep[EP_GPS_LAG], ep[EP_GPS_LAG_S] = per["gps_lag"], per["gps_lag"] / control_hz
    if sensors.baro is not None:
        ep[EP_HAS_BARO], ep[EP_BARO_EVERY] = 1.0, per["baro"]
        ep[EP_BARO_STD], ep[EP_BARO_DRIFT] = sensors.baro.altitude_std, sensors.baro.drift
        ep[EP_BARO_H0] = sensors.baro.ground_altitude
    if sensors.mag is not None:
        ep[EP_HAS_MAG], ep[EP_MAG_EVERY] = 1.0, per["mag"]
        ep[EP_MAG_STD] = sensors.mag.axis_std
        ep[EP_MAG_FIELD:EP_MAG_FIELD + 3] = sensors.mag.world_field(frame)
        ep[EP_MAG_HARD:EP_MAG_HARD + 3] = sensors.mag.hard_iron
    pack_sensor_faults(ep, sensors.faults)
    if estimator is not None:
        ep[EP_TYPE] = {"truth": EST_TRUTH, "complementary": EST_COMPLEMENTARY,
                       "ekf": EST_EKF}[estimator.type]
        ep[EP_ATT_ERR:EP_ATT_ERR + 3] = estimator.initial_attitude_error
        ep[EP_P0_POS], ep[EP_P0_VEL] = estimator.position_std, estimator.velocity_std
        ep[EP_P0_ATT] = estimator.attitude_std
        ep[EP_P0_BG], ep[EP_P0_BA] = estimator.gyro_bias_std, estimator.accel_bias_std
        ep[EP_CONV_T] = estimator.converge_time
        ep[EP_KP], ep[EP_KI], ep[EP_KPOS] = estimator.kp, estimator.ki, estimator.position_gain
        if estimator.output_tau > 0.0:
            ep[EP_OUT_DECAY] = math.exp(-1.0 / (control_hz * estimator.output_tau))
    return ep
