"""The Kalman estimator's per-frame recursion, compiled: both stages of ``estimation.kalman``
(inclination EKF with gyro bias, pose-model static stage), its gate and its counters, for one
frame or a whole batch, in one loop that ``update`` and ``run`` share.

Why compiled, and why numba: the recursion is sequential (each frame's gain depends on the last
frame's covariance) and its per-link algebra is a few dozen flops on 2x2 and (2n)x(2n) blocks, so
numpy cannot vectorise it over time and costs microseconds per call on arrays this small, and
plain Python floats are slower still. ``numba.njit(cache=True)`` compiles the same Python
functions to machine code (no second implementation in another language, no build step in the
wheel), and the cache keeps the compile to the first call on a machine (measured by
``benchmarks/scripts/speed_estimator.py --compile``). Cython or a C extension would add a compiler to
every install; ``numba`` ships manylinux wheels.

State layout (float64 arrays owned by ``KalmanEstimator``):

- ``links`` (n, LINK_COLUMNS): per link the columns named below (theta [rad], gyro bias [rad/s],
  the 2x2 covariance P_tt, P_tb, P_bb, the static residual's slow mean and ringing power
  [rad, rad^2], the accelerometer disturbance power [(m/s^2)^2], the last S [rad] and the
  pose model's variance of the link's deflection dq_i = S_i - S_{i-1} [rad^2], the time since
  the link's filter started [s], started (0/1), the dynamic rate at the last gyro sample and its
  mean square [rad/s, (rad/s)^2], the time the link has coasted without its gyro [s] and the
  part of P_tt that coasting added and the accelerometer has not yet removed [rad^2]; the outage
  bridge's phase (``IDLE`` ..), its pre-outage samples held and their ring's head, its
  post-outage samples, and the ringing's frequency it searches about [Hz]);
- ``coef`` (n, m), m = 2n: the static coefficients a_i of S_i = a_i . phi; ``coef_cov``
  (n m, n m): their joint covariance as the filter models it, link i's at rows and columns
  i m .. i m + m - 1 (``walk``), without the accelerometer biases, which the coefficients absorb;
- ``error_cov`` (n (m + 2), n (m + 2)): the actual covariance of the coefficients' error and of
  each IMU's accelerometer bias over g on its two in-plane axes [rad^2], link i's at rows and
  columns i (m + 2) .. i (m + 2) + m + 1 (``error_update``);
- ``sums`` (n, 2 + 2n): the open averaging window's [sum w, sum w e, sum w phi];
- ``clock`` (CLOCK_SIZE,): last stamp, block start, speed^2 dt over the block, window start, and
  the time before which the estimates are invalid after a break in the stream [s];
- ``window_q0`` (n,): the encoder angles at the window's start [rad];
- ``q_prev`` (n,): the encoder angles of the last frame [rad] (a pose jump breaks the chain);
- ``bridge`` (n, 4, N): per link the outage bridge's samples, N over an averaging window: times
  [s] and theta - Q_i [rad] of the last window at rest before a gyro outage (a ring), then of the
  window after it;
- ``counts`` (n, 5) int64: invalid, gated, down-weighted samples; outages bridged, not bridged.

``constants`` (CONSTANT_NAMES, float64) carries the parameters the recursion reads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from flexsag.estimation.link_signals import A_JOINT, FX, FY, OMEGA, SIGNALS, frame_signals

THETA, BIAS, P_TT, P_TB, P_BB, RING_MEAN, RING_POWER, DIST2, STATIC, DEFLECTION_VAR, RUNNING_S, \
    STARTED, RATE_DYN, RATE_POWER, COAST_S, COAST_VAR, BRIDGE, BRIDGE_SAMPLES, BRIDGE_HEAD, \
    BRIDGE_POST, BRIDGE_HZ = range(21)
LINK_COLUMNS = 21
IDLE, PENDING, COLLECTING, RESUMING = range(4)
"""Phases of the outage bridge (``track_bridge``): none; the gyro lost at rest, its coasting
variance held out of P_tt; the window after the outage being collected; bridged, the static stage
waiting for the next window's start."""
T_PREV, BLOCK_T0, BLOCK_SPEED2_DT, WINDOW_T0, VALID_FROM = range(5)
CLOCK_SIZE = 5
INVALID, GATED, DOWNWEIGHTED_COUNT, BRIDGED, UNBRIDGED = range(5)
COUNTS = 5
BRIDGE_FIT_SAMPLES = 50
"""Samples per window the bridge's fit takes, every k-th: 100 Hz over the default 0.5 s window,
tens per period of a first mode, and the fit is searched over a few hundred frequencies and
dampings in one frame (``benchmarks/scripts/speed_estimator.py --bridge`` times it)."""
BRIDGE_COARSE = 61
"""Frequencies of the bridge's coarse search, log-spaced over a factor 4 about the ringing's
measured frequency; then ``BRIDGE_FINE`` within one coarse step of the best, at each damping of
``BRIDGE_ZETAS``."""
BRIDGE_FINE = 41
BRIDGE_ZETAS = (0.0, 0.005, 0.01, 0.02, 0.04)
"""Damping ratios the bridge's fine search tries (a structure's first mode: 0.5-4 %)."""

CONSTANT_NAMES = ("g", "acc_var", "colored", "ringing_colored", "gate", "arw2",
                  "bias_rw2", "coast2", "coast_hold_s", "compensation_error", "disturbance_time_s",
                  "ringing_mean_s", "ringing_power_s", "dynamic_rest2", "static_rw2",
                  "static_pose2", "static_rest_speed_rad_s", "static_block_s",
                  "static_average_s", "downweighted", "gap_s", "jump_rad", "theta_initial_var",
                  "bridge_gate")
(G, ACC_VAR, COLORED, RINGING_COLORED, GATE, ARW2, BIAS_RW2, COAST2, COAST_HOLD, COMP_ERROR,
 DISTURBANCE_TIME, RING_MEAN_S, RING_POWER_S, DYNAMIC_REST2, STATIC_RW2, STATIC_POSE2,
 REST_SPEED, BLOCK_S, AVERAGE_S, DOWNWEIGHTED, GAP_S, JUMP_RAD,
 THETA_INITIAL_VAR, BRIDGE_GATE) = range(len(CONSTANT_NAMES))

COMPILE = {"cache": True, "error_model": "numpy"}
"""numba options of every function here: IEEE division (every divisor is checked or a positive
parameter) instead of a ZeroDivisionError test per division, which costs the loop about a fifth
of its speed (``benchmarks/scripts/speed_estimator.py``)."""


@njit(**COMPILE)
def specific_force_model(theta_rad: float, g_m_s2: float) -> tuple[float, float]:
    """h(theta): the in-plane specific force at rest in the link's (x along, y normal) frame
    after eqs (7)-(11), g (sin theta, cos theta) [m/s^2] (the inclination of eq 5 inverted)."""
    return g_m_s2 * math.sin(theta_rad), g_m_s2 * math.cos(theta_rad)


@njit(**COMPILE)
def specific_force_jacobian(theta_rad: float, g_m_s2: float) -> tuple[float, float]:
    """H = dh/dtheta = g (cos theta, -sin theta) [m/s^2 per rad]."""
    return g_m_s2 * math.cos(theta_rad), -g_m_s2 * math.sin(theta_rad)


@njit(**COMPILE)
def predict(link, c, dt: float, omega: float, rate_encoders: float) -> None:
    """theta <- theta + (omega - b) dt (F = [[1, -dt], [0, 1]]), and the dynamic rate
    omega - b - (encoders' rate) kept for ``coast``. ``link`` is one row of ``links``, ``c``
    the constants."""
    link[THETA] += (omega - link[BIAS]) * dt
    link[P_TT] += dt * (dt * link[P_BB] - 2.0 * link[P_TB]) + c[ARW2] * dt
    link[P_TB] -= dt * link[P_BB]
    link[P_BB] += c[BIAS_RW2] * dt
    link[RATE_DYN] = omega - link[BIAS] - rate_encoders
    link[COAST_S] = 0.0


@njit(**COMPILE)
def coast_variance(link, c, t: float) -> float:
    """Variance of what a coast of ``t`` seconds misses of the link's bending [rad^2]: a bending
    at omega (omega^2 = rate power / deflection power, a narrowband ringing) turns the held rate
    by its acceleration, (rate omega t^2 / 2)^2, and past the hold the encoders miss the whole
    rate, (rate (t - coast_hold_s))^2; at most twice the ringing's power (two phases of a
    bounded oscillation), nothing where nothing rings."""
    ring2, rate2 = link[RING_POWER], link[RATE_POWER]
    if ring2 <= 0.0:
        return 0.0
    beyond = max(0.0, t - c[COAST_HOLD])
    t2 = t * t
    return min(rate2 * (rate2 / ring2 * t2 * t2 / 4.0 + beyond * beyond), 2.0 * ring2)


@njit(**COMPILE)
def coast(link, c, dt: float, rate_encoders: float, into_p: bool) -> None:
    """theta without its gyro (F = I): the encoders' rate plus the last dynamic rate (what the
    link turned beyond its joints: ringing), held and fading with ``coast_hold_s``; ``COAST_VAR``
    grows by ``coast_variance`` plus the coasting random walk, and so does P_tt ``into_p`` (not
    while the outage bridge holds it apart, ``track_bridge``): it keeps that part of P_tt until
    accelerometer updates remove it (each shrinks it as it shrinks P_tt); the bias walks as in
    ``predict``."""
    t0 = link[COAST_S]
    t1 = t0 + dt
    link[COAST_S] = t1
    link[THETA] += (rate_encoders + link[RATE_DYN] * math.exp(-t1 / c[COAST_HOLD])) * dt
    grown = coast_variance(link, c, t1) - coast_variance(link, c, t0) + c[COAST2] * dt
    if into_p:
        link[P_TT] += grown
    link[COAST_VAR] += grown
    link[P_BB] += c[BIAS_RW2] * dt


@njit(**COMPILE)
def accelerometer_update(link, c, ex: float, ey: float, jx: float, jy: float, r: float,
                         coast_in_p: bool) -> bool:
    """EKF update with the innovation (ex, ey) = f - h(theta) of a specific force of noise
    variance r per axis and H = dh/dtheta = (jx, jy) = g v (``specific_force_jacobian``); False
    when the innovation is outside the chi-square gate. With v = [cos theta, -sin theta] the
    update is exactly a scalar one along v; the component across v only enters the gate.
    ``COAST_VAR`` shrinks with P_tt when it is part of it (``coast_in_p``)."""
    g = c[G]
    along = (jx * ex + jy * ey) / g
    across2 = ex * ex + ey * ey - along * along
    p_tt, p_tb, p_bb = link[P_TT], link[P_TB], link[P_BB]
    d = r + p_tt * g * g
    if along * along / d + across2 / r > c[GATE]:
        return False
    k = g / d
    link[THETA] += p_tt * k * along
    link[BIAS] += p_tb * k * along
    gk = g * k
    link[P_TT] = p_tt - p_tt * p_tt * gk
    if coast_in_p:
        link[COAST_VAR] *= 1.0 - p_tt * gk
    link[P_TB] = p_tb - p_tt * p_tb * gk
    link[P_BB] = p_bb - p_tb * p_tb * gk
    return True


@njit(**COMPILE)
def track_disturbance(link, c, dt: float, ex: float, ey: float) -> None:
    """Excess power of the accelerometer innovation (ex, ey) over its white noise, per axis,
    averaged over ``disturbance_time_s``: what the model leaves out, seen where it enters."""
    excess = max(0.0, 0.5 * (ex * ex + ey * ey) - c[ACC_VAR])
    link[DIST2] += min(1.0, dt / c[DISTURBANCE_TIME]) * (excess - link[DIST2])


@njit(**COMPILE)
def track_ringing(link, c, dt: float, residual: float) -> float:
    """Slow mean of the static residual and the mean square of the deviation from it: the
    ringing's power [rad^2]; over the same time the dynamic rate's mean square [(rad/s)^2]."""
    link[RING_MEAN] += min(1.0, dt / c[RING_MEAN_S]) * (residual - link[RING_MEAN])
    deviation = residual - link[RING_MEAN]
    w = min(1.0, dt / c[RING_POWER_S])
    link[RING_POWER] += w * (deviation * deviation - link[RING_POWER])
    link[RATE_POWER] += w * (link[RATE_DYN] * link[RATE_DYN] - link[RATE_POWER])
    return link[RING_POWER]


@njit(**COMPILE)
def accumulate_static(sums, residual: float, r: float, phi) -> None:
    """Add one frame's static residual (accelerometer inclination - Q_i - a_i . phi, of
    variance r) to the open window's weighted sums [sum w, sum w e, sum w phi]."""
    w = 1.0 / r
    sums[0] += w
    sums[1] += w * residual
    for k in range(phi.size):
        sums[2 + k] += w * phi[k]


@njit(**COMPILE)
def static_noise(p_tt: float, colored: float, rest2: float, ringing2: float) -> float:
    """Variance of one frame's theta - Q_i as a measurement of S_i at rest [rad^2]: theta's own
    (``p_tt``), and the ringing and what else moves the link at rest (``ringing2``, ``rest2``),
    coloured over ``colored`` samples."""
    return p_tt + colored * (rest2 + ringing2)


@njit(**COMPILE)
def coast_negligible(coast_var: float, average_s: float, noise: float, dt: float) -> bool:
    """Whether theta's coasting error not yet corrected (``coast_var``) is below a window's
    noise, so that theta - Q_i measures S_i again (``noise`` per frame of ``dt``, averaged over
    ``average_s``)."""
    return coast_var * average_s <= noise * dt


@njit(**COMPILE)
def ringing_hz(link) -> float:
    """The ringing's frequency from the dynamic rate's and the static residual's mean squares,
    omega^2 = rate power / deflection power [Hz]; 0 where nothing rings."""
    if not (link[RING_POWER] > 0.0 and link[RATE_POWER] > 0.0):
        return 0.0
    return math.sqrt(link[RATE_POWER] / link[RING_POWER]) / (2.0 * math.pi)


@njit(**COMPILE)
def window_moments(times, values, t_ref: float, y_ref: float, w: float, zeta: float,
                   stride: int) -> tuple[float, float, float, float, float, float, float, float,
                                         float, float]:
    """Over every ``stride``-th sample of one window, with y = value - ``y_ref``, s = time -
    ``t_ref`` and the mode's basis c, d = e^(-zeta w s) (cos w s, sin w s): the count, the means
    of y, c, d and the centred sums of squares and products yy, cc, dd, cd, yc, yd."""
    n = sy = sc = sd = syy = scc = sdd = scd = syc = syd = 0.0
    for j in range(0, times.size, stride):
        y, u = values[j] - y_ref, times[j] - t_ref
        e = math.exp(-zeta * w * u) if zeta > 0.0 else 1.0
        bc, bd = e * math.cos(w * u), e * math.sin(w * u)
        n += 1.0
        sy += y
        sc += bc
        sd += bd
        syy += y * y
        scc += bc * bc
        sdd += bd * bd
        scd += bc * bd
        syc += y * bc
        syd += y * bd
    my, mc, md = sy / n, sc / n, sd / n
    return (n, my, mc, md, syy - n * my * my, scc - n * mc * mc, sdd - n * md * md,
            scd - n * mc * md, syc - n * my * mc, syd - n * my * md)


@njit(**COMPILE)
def bridge_fit(buf, hz: float, zeta: float, stride: int) -> tuple[float, float, float]:
    """Least squares over the bridge's samples (``buf`` (4, N): pre times and values, post times
    and values) of y = m_pre [pre] + m_post [post] + a c + b d, the mode's basis c, d =
    e^(-zeta w s) (cos w s, sin w s), s = t - (first post time), w = 2 pi ``hz`` (``hz`` 0: the
    offsets alone). The offsets are profiled out (each window's means, ``window_moments``),
    leaving a 2x2 normal system M (a, b) = r in the centred sums. Returns the residual sum of
    squares, the step m_post - m_pre = dy - g . (a, b) [rad] (dy, g: the windows' differences in
    the means of y and of c, d) and its variance per unit residual variance, 1/n_pre + 1/n_post
    + g' M^-1 g."""
    w = 2.0 * math.pi * hz
    t_ref, y_ref = buf[2, 0], buf[1, 0]
    n0, y0, c0, d0, yy0, cc0, dd0, cd0, yc0, yd0 = window_moments(buf[0], buf[1], t_ref, y_ref, w,
                                                                  zeta, stride)
    n1, y1, c1, d1, yy1, cc1, dd1, cd1, yc1, yd1 = window_moments(buf[2], buf[3], t_ref, y_ref, w,
                                                                  zeta, stride)
    rss, step, factor = yy0 + yy1, y1 - y0, 1.0 / n0 + 1.0 / n1
    if hz <= 0.0:
        return rss, step, factor
    m_cc, m_dd, m_cd, r_c, r_d = cc0 + cc1, dd0 + dd1, cd0 + cd1, yc0 + yc1, yd0 + yd1
    det = m_cc * m_dd - m_cd * m_cd
    if not det > 1e-12 * (m_cc * m_dd):
        return math.inf, step, math.inf
    a, b = (m_dd * r_c - m_cd * r_d) / det, (m_cc * r_d - m_cd * r_c) / det
    gc, gd = c1 - c0, d1 - d0
    return (max(0.0, rss - a * r_c - b * r_d), step - a * gc - b * gd,
            factor + (m_dd * gc * gc - 2.0 * m_cd * gc * gd + m_cc * gd * gd) / det)


@njit(**COMPILE)
def bridge_offset(buf, hz: float, c) -> tuple[float, float]:
    """theta's coasting error over an outage at rest, measured by the ringing's continuity: S_i
    did not change (the joints rested), so the mean of theta - Q_i after the outage less its
    mean before is the error, once the ringing, one narrowband mode, is fitted out
    (``bridge_fit``) at the frequency and damping that fit best (searched about ``hz``, the
    ringing's measured frequency, ``BRIDGE_COARSE``). Returns the error [rad] and its variance
    [rad^2]: the residual's, coloured over ``ringing_correlation_s``."""
    size = buf.shape[1]
    stride = max(1, size // BRIDGE_FIT_SAMPLES)
    if hz > 0.0:
        best, best_hz = math.inf, hz
        for j in range(BRIDGE_COARSE):
            f = hz * 4.0 ** (j / (BRIDGE_COARSE - 1) - 0.5)
            ss = bridge_fit(buf, f, 0.0, stride)[0]
            if ss < best:
                best, best_hz = ss, f
        step = 4.0 ** (1.0 / (BRIDGE_COARSE - 1))
        best, delta, factor = math.inf, 0.0, 0.0
        for j in range(BRIDGE_FINE):
            f = best_hz * step ** (2.0 * j / (BRIDGE_FINE - 1) - 1.0)
            for zeta in BRIDGE_ZETAS:
                ss, d, v = bridge_fit(buf, f, zeta, stride)
                if ss < best:
                    best, delta, factor = ss, d, v
        params = 4
    else:
        best, delta, factor = bridge_fit(buf, 0.0, 0.0, stride)
        params = 2
    samples = 2 * ((size + stride - 1) // stride)
    colored = max(1.0, c[RINGING_COLORED] / stride)
    return delta, factor * best / max(1, samples - params) * colored


@njit(**COMPILE)
def resolve_bridge(link, buf, count, c) -> None:
    """The bridge's window after the outage is full: take its measured coasting error out of
    theta when it is better known than the coast's own variance and consistent with it (a
    chi-square test), else hand the coasting variance back to P_tt for the accelerometer to
    correct (``kalman_frames.link_step``); counted either way."""
    delta, var = bridge_offset(buf, link[BRIDGE_HZ], c)
    coast_var = link[COAST_VAR]
    link[BRIDGE_SAMPLES] = 0.0
    if var < coast_var and delta * delta <= c[BRIDGE_GATE] * (coast_var + var):
        link[THETA] -= delta
        link[COAST_VAR] = var
        link[P_TT] += var
        link[BRIDGE] = RESUMING
        count[BRIDGED] += 1
    else:
        link[P_TT] += coast_var
        link[BRIDGE] = IDLE
        count[UNBRIDGED] += 1


@njit(**COMPILE)
def bridge_phase(link, count, sums, c, dt: float, gyro_ok: bool, at_rest: bool, size: int) -> None:
    """The outage bridge's phase before the frame's predict or coast (``track_bridge``): a gyro
    lost at rest after a full window at rest starts it; the joints moving ends it, the coasting
    variance handed back to P_tt (the pose, and with it S_i, may have changed); the gyro back
    either ends it (the coast too short to matter, ``coast_negligible``) or opens the window
    after the outage, the static stage's open window dropped (a mean over part of a period of
    the ringing is biased). A sample lost in that window is skipped (``track_bridge``); a gap
    there long enough to coast off by more than a window's noise starts the outage over."""
    phase = link[BRIDGE]
    if (phase == PENDING or phase == COLLECTING) and not at_rest:
        link[P_TT] += link[COAST_VAR]
        link[BRIDGE] = IDLE
        link[BRIDGE_SAMPLES] = 0.0
        count[UNBRIDGED] += 1
    elif phase == IDLE and not gyro_ok and at_rest and link[BRIDGE_SAMPLES] >= size:
        link[BRIDGE] = PENDING
        link[BRIDGE_HZ] = ringing_hz(link)
    elif phase == COLLECTING and not gyro_ok:
        noise = static_noise(link[P_TT], c[RINGING_COLORED], c[DYNAMIC_REST2], link[RING_POWER])
        if not coast_negligible(coast_variance(link, c, link[COAST_S] + dt), c[AVERAGE_S], noise, dt):
            link[BRIDGE] = PENDING
    elif phase == PENDING and gyro_ok:
        noise = static_noise(link[P_TT], c[RINGING_COLORED], c[DYNAMIC_REST2], link[RING_POWER])
        if coast_negligible(link[COAST_VAR], c[AVERAGE_S], noise, dt):
            link[P_TT] += link[COAST_VAR]
            link[BRIDGE] = IDLE
        else:
            link[BRIDGE] = COLLECTING
            link[BRIDGE_POST] = 0.0
            sums[:] = 0.0


@njit(**COMPILE, inline="always")
def track_bridge(link, bridges, i: int, t: float, y: float, gyro_ok: bool, at_rest: bool) -> None:
    """After the frame's predict: link i's theta - Q_i (``y``) at time ``t`` into the ring of the
    last window at rest (no outage under way), or into the window after the outage
    (``collect_bridge``). (Indexed, not a view of link i's samples, and inlined: it runs every
    frame, and a call per frame and link is as costly as the link's arithmetic.)"""
    phase = link[BRIDGE]
    if phase == COLLECTING:
        if gyro_ok:
            collect_bridge(link, bridges, i, t, y)
    elif phase != PENDING:
        if not at_rest:
            link[BRIDGE_SAMPLES] = 0.0
        elif gyro_ok:
            j = int(link[BRIDGE_HEAD])
            bridges[i, 0, j], bridges[i, 1, j] = t, y
            link[BRIDGE_HEAD] = j + 1 if j + 1 < bridges.shape[2] else 0
            if link[BRIDGE_SAMPLES] < bridges.shape[2]:
                link[BRIDGE_SAMPLES] += 1.0


@njit(**COMPILE)
def collect_bridge(link, bridges, i: int, t: float, y: float) -> None:
    """Link i's theta - Q_i (``y``) at time ``t`` into the window after the outage; ``frames``
    resolves it at the end of the frame that fills it (``resolve_bridge``)."""
    j = int(link[BRIDGE_POST])
    bridges[i, 2, j], bridges[i, 3, j] = t, y
    link[BRIDGE_POST] = j + 1


@njit(**COMPILE)
def dot(u, v) -> float:
    """u . v of two equally long vectors."""
    total = 0.0
    for k in range(u.size):
        total += u[k] * v[k]
    return total


@njit(**COMPILE)
def link_step(links, coefs, all_sums, counts, bridges, i: int, c, t: float, dt: float, ok: bool,
              omega: float, fx: float, fy: float, a_joint: float, q_cum: float, qd_cum: float, phi,
              at_rest: bool) -> bool:
    """Both stages of link i for one frame, with the outage bridge; returns whether the
    accelerometer was used. (The loop passes whole arrays and an index: a row view per call costs
    more than the link's arithmetic.)"""
    link, coef, sums, count = links[i], coefs[i], all_sums[i], counts[i]
    acc_ok = ok and math.isfinite(fx) and math.isfinite(fy) and (fx != 0.0 or fy != 0.0)
    gyro_ok = ok and math.isfinite(omega)
    count[INVALID] += not acc_ok
    if link[STARTED] == 0.0:
        if not acc_ok:
            link[THETA] = q_cum
            return False
        link[STARTED] = 1.0
        link[THETA] = math.atan2(fx, fy)
        return True
    link[RUNNING_S] += dt
    if not (gyro_ok and link[BRIDGE] == IDLE):  # (the common case, which changes nothing)
        bridge_phase(link, count, sums, c, dt, gyro_ok, at_rest, bridges.shape[2])
    bridging = link[BRIDGE] == PENDING or link[BRIDGE] == COLLECTING
    if gyro_ok:
        predict(link, c, dt, omega, qd_cum)
    else:
        coast(link, c, dt, qd_cum, not bridging)
    track_bridge(link, bridges, i, t, link[THETA] - q_cum, gyro_ok, at_rest)
    if not acc_ok:
        return False
    r = (c[ACC_VAR] + c[RINGING_COLORED] * link[DIST2]
         + c[COLORED] * (c[COMP_ERROR] * a_joint) ** 2)
    hx, hy = specific_force_model(link[THETA], c[G])
    jx, jy = specific_force_jacobian(link[THETA], c[G])
    track_disturbance(link, c, dt, fx - hx, fy - hy)
    used = accelerometer_update(link, c, fx - hx, fy - hy, jx, jy, r, not bridging)
    count[GATED] += not used
    count[DOWNWEIGHTED_COUNT] += used and r >= c[DOWNWEIGHTED] * c[ACC_VAR]
    residual = link[THETA] - q_cum - dot(coef, phi)
    ringing2 = track_ringing(link, c, dt, residual)
    # theta - Q measures S once the filter has settled from its first sample: one averaging
    # window after its start (the window before is its own start-up transient); not while an
    # outage is being bridged, nor in the rest of the window it was bridged in
    if at_rest and link[RUNNING_S] >= c[AVERAGE_S] and link[BRIDGE] == IDLE:
        r_static = static_noise(link[P_TT], c[RINGING_COLORED], c[DYNAMIC_REST2], ringing2)
        # theta's coasting error not yet corrected is common to every window after a gap, so
        # no average removes it: theta - Q measures S again once it is below a window's noise;
        # until then the accelerometer's own inclination does (a sample the gate let through),
        # with its noise, the unmodelled accelerations and the ringing
        if coast_negligible(link[COAST_VAR], c[AVERAGE_S], r_static, dt):
            accumulate_static(sums, residual, r_static, phi)
        elif used:
            offset = math.atan2(fx, fy) - link[THETA]
            offset = math.atan2(math.sin(offset), math.cos(offset))
            r_acc = r / (c[G] * c[G]) + c[RINGING_COLORED] * (c[DYNAMIC_REST2] + ringing2)
            accumulate_static(sums, residual + offset, r_acc, phi)
    return used


@njit(**COMPILE)
def walk(coef_cov, n: int, m: int, row: int, pose_var: float, rest_var: float) -> None:
    """The static coefficients' random walk over one block into a joint covariance whose links
    take ``row`` rows each, their m coefficients first (``coef_cov``, ``error_cov``; the biases
    are constant): with the pose, each link's deflection dq_j = S_j - S_{j-1} drifts by
    ``pose_var`` per coefficient, independently of the others, so S_i, their sum over j <= i,
    shares min(i, k) of those drifts with S_k (what the small-deflection model leaves out
    accrues along the chain); at rest, each S drifts on its own by ``rest_var`` (creep,
    temperature) [rad^2]."""
    for i in range(n):
        for k in range(n):
            var = (min(i, k) + 1) * pose_var + (rest_var if i == k else 0.0)
            for a in range(m):
                coef_cov[i * row + a, k * row + a] += var


@njit(**COMPILE)
def static_update(coef, coef_cov, i: int, h, innovation: float, r: float, gain) -> None:
    """The linear Kalman update of every link's coefficients ``coef`` (n, m) with link i's
    window: its mean residual ``innovation`` of h . a_i [rad], of variance ``r`` [rad^2]; the
    gain (n m) into ``gain``. The walk correlates the links (``walk``), so link i's measurement
    also corrects the others."""
    row = h.size
    size = coef_cov.shape[0]
    ph = np.zeros(size)
    for a in range(size):
        for b in range(row):
            ph[a] += coef_cov[a, i * row + b] * h[b]
    gain_denominator = r
    for b in range(row):
        gain_denominator += h[b] * ph[i * row + b]
    flat = coef.reshape(size)
    for a in range(size):
        gain[a] = ph[a] / gain_denominator
        flat[a] += gain[a] * innovation
    for a in range(size):
        for b in range(size):
            coef_cov[a, b] -= gain[a] * ph[b]


@njit(**COMPILE)
def error_update(error_cov, gain, i: int, h, own_cos: float, own_sin: float, r: float) -> None:
    """The actual error covariance ``error_cov`` (``kalman_frames`` layout) through one update of
    the static stage with the filter's ``gain`` (n m) on link i's window. The window's mean is
    h . a_i + (b_x cos theta_i - b_y sin theta_i) / g + noise of variance ``r``, theta_i's
    cosine and sine ``own_cos`` and ``own_sin``, but the gain was set without the bias
    (``coef_cov``), so the coefficients absorb it: e <- e + gain (w . [e, beta] + noise), w the
    measurement's row (-h on a_i, the bias' two on its own). This is the sensitivity analysis
    of a filter that leaves a state out (Gelb, *Applied Optimal Estimation*, ch. 7): the estimate
    is the filter's, its 1-sigma what its error is. After a move to a pose not yet measured that
    is less than the bias' whole floor: the coefficients carry there only the part of the bias
    that the poses measured share with it."""
    m = h.size
    n = gain.size // m
    row = m + 2
    size = error_cov.shape[0]
    g = np.zeros(size)
    for k in range(n):
        for a in range(m):
            g[k * row + a] = gain[k * m + a]
    w = np.zeros(size)
    for a in range(m):
        w[i * row + a] = -h[a]
    w[i * row + m] = own_cos
    w[i * row + m + 1] = -own_sin
    ew = error_cov @ w
    s = w @ ew + r
    for a in range(size):
        for b in range(size):
            error_cov[a, b] += g[a] * ew[b] + ew[a] * g[b] + s * g[a] * g[b]


@njit(**COMPILE)
def deflection_variance(error_cov, phi, i: int) -> float:
    """The variance of link i's deflection dq_i = (a_i - a_{i-1}) . phi [rad^2] from the actual
    error covariance (link 1: S_1's)."""
    m = phi.size
    own, parent = i * (m + 2), (i - 1) * (m + 2)
    total = 0.0
    for a in range(m):
        for b in range(m):
            block = error_cov[own + a, own + b]
            if i:
                block += (error_cov[parent + a, parent + b] - error_cov[own + a, parent + b]
                          - error_cov[parent + a, own + b])
            total += phi[a] * block * phi[b]
    return total


@njit(**COMPILE)
def close_block(links, coef, coef_cov, error_cov, sums, clock, window_q0, c, t: float, phi, q,
                predicted_out) -> None:
    """Predict the static stage (``walk`` over the block, faster while the joints move); once
    the averaging window is full, the linear Kalman update with each link's averaged
    measurement (``static_update``) and the actual error covariance through it
    (``error_update``); refresh the output variances at the current pose from the latter.
    ``predicted_out`` (n m, n m) receives the covariance before the update (for the backward
    pass).

    A window over which the encoders moved faster than ``static_rest_speed_rad_s`` is not
    used even if the reference rested (a compensation controller slewing the joints): the
    pose model would otherwise be fitted to pose changes of a fraction of a degree, in
    directions that a later move of tens of degrees extrapolates many times over."""
    window_s = t - clock[WINDOW_T0]
    full = window_s >= c[AVERAGE_S] - 0.5 * c[BLOCK_S]
    moved = np.max(np.abs(q - window_q0))
    resting = moved <= c[REST_SPEED] * window_s
    n, m = links.shape[0], phi.size
    pose_var = c[STATIC_POSE2] * clock[BLOCK_SPEED2_DT]
    rest_var = c[STATIC_RW2] * (t - clock[BLOCK_T0])
    walk(coef_cov, n, m, m, pose_var, rest_var)
    walk(error_cov, n, m, m + 2, pose_var, rest_var)
    predicted_out[:] = coef_cov
    if full:
        window_coef = coef.copy()  # the coefficients the window's residuals were taken with
        gain = np.empty(n * m)
        for i in range(n):
            # (a window an outage is under way in is cut short: its mean over part of a
            # period of the ringing is biased)
            if sums[i, 0] > 0.0 and resting and links[i, BRIDGE] == IDLE:
                h = sums[i, 2:] / sums[i, 0]
                innovation = sums[i, 1] / sums[i, 0] - dot(coef[i] - window_coef[i], h)
                static_update(coef, coef_cov, i, h, innovation, 1.0 / sums[i, 0], gain)
                error_update(error_cov, gain, i, h, math.cos(links[i, THETA]),
                             math.sin(links[i, THETA]), 1.0 / sums[i, 0])
            sums[i] = 0.0
            if links[i, BRIDGE] == RESUMING:
                links[i, BRIDGE] = IDLE
    for i in range(n):
        links[i, DEFLECTION_VAR] = deflection_variance(error_cov, phi, i)
    clock[BLOCK_T0] = t
    clock[BLOCK_SPEED2_DT] = 0.0
    if full:
        clock[WINDOW_T0] = t
        window_q0[:] = q


@njit(**COMPILE)
def output(links, used, values_out, valid_out, k: int, settled: bool) -> None:
    """Row k of the outputs, ``values_out`` (3, T, n) inclination, deflection and its 1-sigma
    [rad] and ``valid_out`` (T, n): dq_i = S_i - S_{i-1} (eq 4 at the static equilibrium) with
    its variance (``deflection_variance``); valid where the link has started and used its
    sample, and, after a break in the stream, once an averaging window has passed
    (``restart``)."""
    for i in range(links.shape[0]):
        parent = links[i - 1, STATIC] if i else 0.0
        values_out[0, k, i] = links[i, THETA]
        values_out[1, k, i] = links[i, STATIC] - parent
        values_out[2, k, i] = math.sqrt(links[i, DEFLECTION_VAR])
        valid_out[k, i] = used[i] and links[i, STARTED] != 0.0 and settled


@njit(**COMPILE)
def broken_chain(dt: float, q, q_prev, qd, c) -> bool:
    """Whether the step from the last frame breaks the gyro's chain: a gap in time (longer than
    ``gap_s``) or a pose jump (a joint moved by more than its rate explains plus ``jump_rad``)."""
    if dt > c[GAP_S]:
        return True
    for j in range(q.size):
        if abs(q[j] - q_prev[j]) > abs(qd[j]) * dt + c[JUMP_RAD]:
            return True
    return False


@njit(**COMPILE)
def restart(links, sums, clock, window_q0, q, q_prev, t: float, dt: float, c) -> None:
    """After a broken chain: every link restarts from its accelerometer with theta's variance as
    at the start, its coasting and averaging window dropped (they span the gap); the static
    coefficients, which depend on the pose and not on the time, are kept, drifting by the least
    motion that explains the pose change (the integral of |qd|^2 dt is at least |dq|^2 / dt). The
    estimates are invalid for an averaging window: theta settles from its first sample, and the
    deflection is not measured again before that."""
    moved2 = 0.0
    for j in range(q.size):
        moved2 += (q[j] - q_prev[j]) ** 2
    clock[BLOCK_SPEED2_DT] += moved2 / max(dt, c[BLOCK_S])
    clock[WINDOW_T0] = t
    clock[VALID_FROM] = t + c[AVERAGE_S]
    window_q0[:] = q
    for i in range(links.shape[0]):
        links[i, STARTED] = 0.0
        links[i, RUNNING_S] = 0.0
        links[i, P_TT] = c[THETA_INITIAL_VAR]
        links[i, P_TB] = 0.0
        links[i, RATE_DYN] = 0.0
        links[i, COAST_S] = 0.0
        links[i, COAST_VAR] = 0.0
        links[i, BRIDGE] = IDLE
        links[i, BRIDGE_SAMPLES] = 0.0
        sums[i] = 0.0


@njit(**COMPILE)
def pose_features(q, phi) -> None:
    """phi = [cos Q_1 .. cos Q_n, sin Q_1 .. sin Q_n] with Q_j = q_1 + .. + q_j of one frame's
    joint angles q (n,) [rad], into ``phi``."""
    n = q.size
    total = 0.0
    for j in range(n):
        total += q[j]
        phi[j] = math.cos(total)
        phi[n + j] = math.sin(total)


@njit(**COMPILE)
def frames(t, ok, q, qd, qdd, gyro, acc, geometry, links, coef, coef_cov, error_cov, sums, clock,
           window_q0, q_prev, counts, bridges, c, values_out, valid_out, record, hist_coef, hist_cov,
           hist_predicted, frame_block, frame_phi) -> int:
    """Every frame k of the arrays (T,) / (T, n) / (T, n, 3) in order: the link signals
    (``link_signals.frame_signals`` with the robot's ``geometry`` table), both stages per link,
    the static block's close when due, the output row k (``output``). With ``record``, each
    closed block's coefficients, covariances and predicted covariances go to ``hist_*``, each
    frame's block index and pose features to ``frame_block`` and ``frame_phi``; returns the
    number of blocks recorded. A step that breaks the chain (``broken_chain``) restarts the
    links (``restart``) before the frame is taken in."""
    n = links.shape[0]
    signals = np.empty((SIGNALS, n))
    phi = np.empty(2 * n)
    used = np.zeros(n, np.bool_)
    predicted = np.empty(coef_cov.shape)
    blocks = 0
    for k in range(t.size):
        first = not math.isfinite(clock[T_PREV])
        dt = 0.0 if first else t[k] - clock[T_PREV]
        clock[T_PREV] = t[k]
        speed2 = 0.0
        for i in range(n):
            speed2 += qd[k, i] * qd[k, i]
        if not first and broken_chain(dt, q[k], q_prev, qd[k], c):
            restart(links, sums, clock, window_q0, q[k], q_prev, t[k], dt, c)
            dt = 0.0
        else:
            clock[BLOCK_SPEED2_DT] += dt * speed2
        q_prev[:] = q[k]
        at_rest = speed2 <= c[REST_SPEED] ** 2
        pose_features(q[k], phi)
        frame_signals(q[k], qd[k], qdd[k], gyro[k], acc[k], geometry, signals)
        if first:
            clock[BLOCK_T0] = clock[WINDOW_T0] = t[k]
            window_q0[:] = q[k]
            for i in range(n):
                links[i, DEFLECTION_VAR] = deflection_variance(error_cov, phi, i)
        q_cum = qd_cum = 0.0
        for i in range(n):
            q_cum += q[k, i]
            qd_cum += qd[k, i]
            used[i] = link_step(links, coef, sums, counts, bridges, i, c, t[k], dt, ok[k, i],
                                signals[OMEGA, i], signals[FX, i], signals[FY, i],
                                signals[A_JOINT, i], q_cum, qd_cum, phi, at_rest)
        for i in range(n):
            links[i, STATIC] = dot(coef[i], phi)
            # (here, not in link_step: the fit's code there would keep link_step from being
            # inlined, which costs a fifth of the loop's speed)
            if links[i, BRIDGE] == COLLECTING and links[i, BRIDGE_POST] >= bridges.shape[2]:
                resolve_bridge(links[i], bridges[i], counts[i], c)
        if record:
            frame_block[k] = blocks
            frame_phi[k] = phi
        if t[k] - clock[BLOCK_T0] >= c[BLOCK_S]:
            close_block(links, coef, coef_cov, error_cov, sums, clock, window_q0, c, t[k], phi,
                        q[k], predicted)
            if record:
                hist_coef[blocks] = coef
                hist_cov[blocks] = coef_cov
                hist_predicted[blocks] = predicted
                blocks += 1
        output(links, used, values_out, valid_out, k, t[k] >= clock[VALID_FROM])
    return blocks
