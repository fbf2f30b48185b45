"""Cascaded multicopter controller: position -> velocity -> attitude -> rate -> quad-X mixer.

Pure Python on plain floats (tiny numpy arrays would cost more than the
arithmetic): one :meth:`CascadedController.update` is ~10 us, a whole
autopilot step ~20-30 us. Deterministic: no clock, no randomness, all state
in the objects.

Loops (all once per sync period, T = 20 ms, 50 Hz)
--------------------------------------------------
* Trajectory (:class:`Track`, and the jerk-limited velocity shaping of
  GUIDED): a target point moving with jerk- (10 m/s^3), acceleration-
  (WPNAV_ACCEL) and speed-limited (WPNAV_SPEED/_UP/_DN) profiles, with its
  velocity and acceleration as feed-forward. Its progress is slowed while the
  vehicle lags (ArduCopter's track scaler), so a tilt-limited vehicle does
  not collect a position error it later overshoots.
* Position, P (PSC_POSXY_P 1.5 /s, PSC_POSZ_P 1.0 /s), sqrt-shaped beyond
  the linear region so a large error never asks for more than the
  acceleration limit: ``v_cmd = v_ff + Kp e_p``.
* Velocity, PI (PSC_VELXY_P 4.0 /s, _I 1.0 /s^2; PSC_VELZ_P 4.0, _I 2.0)
  plus acceleration feed-forward (with a 0.1 s lead for the attitude
  response) and a disturbance observer: the accelerometer minus the known
  thrust of the last period is the external acceleration (drag, gusts),
  low-passed (60 ms) and subtracted. The integrators are frozen on the
  ground and while the tilt or thrust limit is active (anti-windup).
* Thrust vector: ``f = a_cmd + g z``; vertical first (thrust limit, at most
  0.8 g down), then the horizontal part is cut to the lean angle limit
  (ANGLE_MAX) and the thrust that is left. Collective = ``m f . z_body``
  (the current body axis), so an attitude transient does not cost altitude.
* Attitude, P on the tilt vector between the current and the desired body z
  axis (ATC_ANG_RLL/PIT_P 5.5 /s; tilt first), yaw separately (ATC_ANG_YAW_P
  2.0 /s, at most 90 deg/s): desired body rates.
* Rate, P with rotor-state feedback (ATC_RAT_RLL/PIT_P 18 /s, Km 0.23;
  yaw 8 /s): ``alpha = Kr (w_cmd - w) - Km alpha_rotors``, torque
  ``I alpha + w x I w``. ``alpha_rotors`` is the angular acceleration the
  rotors make right now: they are a known first-order lag driven by the
  commands this object sent, so their state is predicted exactly (no
  sensor needed); feeding it back is a lead that cancels part of the lag.
* Mixer: thrust-linear (command = thrust / max thrust), hover command
  ``m g / (4 T_max)`` (0.52 for the Iris); priority roll/pitch > collective
  > yaw: the roll/pitch differential is scaled down only if it cannot fit
  into [0, 1] at all, the collective is shifted to make room for it, and yaw
  gets the headroom that is left.

Why 50 Hz works
---------------
Per axis the rate loop sees a double integrator (attitude) behind the
motor lag (tau = 25 ms) and a zero-order hold of T = 20 ms: the command is
held for one period and the sensor sample is taken at the start of it, so
there is no further transport delay. Discretising exactly that (states:
angle, rate, rotor state; ``a = exp(-T/tau) = 0.449``) and placing the
closed-loop poles at s = -15, -15 +- 8j rad/s (|z| = 0.74) gives
Ka = 5.5 /s, Kr = 18 /s, Km = 0.23 (:func:`discrete_gains`): damping 0.88,
attitude bandwidth ~10 rad/s (1.6 Hz), 30x below the 50 Hz sample rate.
Broken at the rotor command the loop crosses over at 17 rad/s with 51 deg
of phase margin and 20 dB of gain margin; the same gains stay stable
(|z| <= 0.91, damping >= 0.4) with the rotor effectiveness +-30 % off or
tau = 35 ms. The translational loops sit a factor 3..5 below (velocity
~4 rad/s, position ~1.5 rad/s), which is all an Iris-class vehicle needs for
waypoint flying: hover error in the simulated gusts is millimetres and the
error against the moving target along a 5 m/s leg stays under 0.3 m.

Longer periods (:func:`rate_loop_margins`, the same gains): 30 ms keeps
47 deg and 16.6 dB, 40 ms 42 deg and 13.7 dB (damping 0.69; at worst 33 deg,
11.5 dB and 0.41 with tau = 35 ms or the rotor effectiveness +-30 %), 60 ms
34 deg and 9.5 dB, 100 ms 18 deg and 4.1 dB. A 40 ms period flies the hover
scenario's square as well (hover error still millimetres), but gains less
speed than the halved tick count suggests, because the physics steps, the
telemetry streams and the mission layer cost the same per simulated second
whatever the period (benchmarks/bench_lockstep.py --periods; the measured
figures are in docs/results.md).

What would need a faster loop: attitude bandwidth towards the rotor
bandwidth (1/tau = 40 rad/s), e.g. for aggressive manoeuvres, strong
turbulence or a much lighter airframe. With a 20 ms hold and the lag,
poles beyond about -20 rad/s lose damping fast (at -20 +- 10j, damping
falls to 0.4 if tau is 35 ms); a 40 rad/s attitude loop wants the rate loop
at 250..400 Hz (ArduCopter runs it at 400 Hz for that reason). Without the
rotor-state feedback, plain P-P gains top out around Ka 6, Kr 15 (poles
-12, -10.5 +- 13j, damping 0.6) at 50 Hz.

Frames: world ENU, body FLU, quaternion world_from_body (w, x, y, z).
Motor order (ArduCopter quad-X): 1 front-right CCW, 2 back-left CCW,
3 front-left CW, 4 back-right CW.
"""

from __future__ import annotations

import math

G = 9.81

# Mixer signs, ArduCopter quad-X order (m1 FR, m2 BL, m3 FL, m4 BR), body FLU:
# roll torque  tau_x = sum(y_i T_i)   -> y = (-a, +a, +a, -a)
# pitch torque tau_y = sum(-x_i T_i)  -> -x = (-a, +a, -a, +a)
# yaw torque   tau_z = k sum(s_i T_i) -> CCW rotors push the body clockwise: (-1, -1, +1, +1)
ROLL_SIGN = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGN = (-1.0, 1.0, -1.0, 1.0)
YAW_SIGN = (-1.0, -1.0, 1.0, 1.0)


def discrete_gains(pole_s=(-15.0, complex(-15.0, 8.0), complex(-15.0, -8.0)), period_s=0.02, tau_s=0.025):
    """Pole placement of the attitude/rate loop on the exact ZOH model (offline design aid).

    Returns (Ka, Kr, Km) for ``alpha = Kr (Ka e_angle - w) - Km alpha_motor``.
    Needs numpy (not used in the hot path). Reference results at T = 20 ms,
    tau = 25 ms:  poles (-10, -12, -14) -> Ka 3.8, Kr 11.3, Km 0.03;
    (-15, -15+-8j) -> Ka 5.5, Kr 18.3, Km 0.23; (-20, -20+-10j) -> Ka 7.1,
    Kr 28.5, Km 0.51, which is already down to damping 0.4 if tau is 35 ms.
    """
    import numpy as np

    t = period_s
    A, B = _zoh_model(period_s, tau_s)
    # Ackermann's formula for a single input.
    zs = [np.exp(complex(p) * t) for p in pole_s]
    coeffs = np.real(np.poly(zs))
    phi = sum(cf * np.linalg.matrix_power(A, 3 - i) for i, cf in enumerate(coeffs))
    ctrb = np.column_stack([B, A @ B, A @ A @ B])
    k = np.array([0.0, 0.0, 1.0]) @ np.linalg.inv(ctrb) @ phi
    kt, kw, km = (float(v) for v in k)
    return kt / kw, kw, km


def _zoh_model(period_s: float, tau_s: float):
    """(A, B) of one roll/pitch axis over one period: states (angle, rate, rotor angular
    acceleration), input the commanded angular acceleration held for the period."""
    import numpy as np

    t, tau = period_s, tau_s
    a = math.exp(-t / tau)
    c = tau / t * (1 - a)
    d2 = tau * (t - tau * (1 - a))
    A = np.array([[1, t, d2], [0, 1, t * c], [0, 0, a]])
    B = np.array([t * t / 2 - d2, t * (1 - c), 1 - a])
    return A, B


def rate_loop_margins(period_s: float = 0.02, tau_s: float = 0.025, gains: "Gains | None" = None,
                      effectiveness: float = 1.0) -> dict[str, float]:
    """Stability of the attitude/rate loop at a sync period (offline design aid, numpy).

    The roll axis on the exact ZOH model (:func:`_zoh_model`), run once per
    ``period_s`` with ``gains`` (default: the shipped :class:`Gains`, ATC_ANG_RLL_P,
    ATC_RAT_RLL_P and the rotor-state feedback) and the rotors' effectiveness scaled
    by ``effectiveness``. Returns ``max_pole_radius`` (< 1: stable),
    ``min_damping`` of the closed-loop poles, and, for the loop broken at the rotor
    command, ``crossover_rad_s``, ``phase_margin_deg`` and ``gain_margin_db``
    (inf when the phase never reaches -180 deg below the Nyquist frequency).
    """
    import numpy as np

    g = gains or Gains()
    t = period_s
    A, B = _zoh_model(period_s, tau_s)
    B = B * effectiveness
    K = np.array([g.rate_roll_p * g.ang_roll_p, g.rate_roll_p, g.rate_motor_fb])
    z = np.linalg.eigvals(A - np.outer(B, K)).astype(complex)
    s = np.log(z) / t
    damping = min(float(-p.real / abs(p)) for p in s)
    w = np.linspace(1e-3, math.pi / t, 20001)
    zi = np.exp(1j * w * t)[:, None, None] * np.eye(3) - A
    loop = np.linalg.solve(zi, np.broadcast_to(B.astype(complex), (len(w), 3))[..., None])[..., 0] @ K
    mag, phase = np.abs(loop), np.unwrap(np.angle(loop))
    below = np.nonzero(mag < 1.0)[0]
    i = int(below[0]) if below.size else len(w) - 1
    pm = 180.0 + math.degrees(float(phase[i])) if below.size else float("nan")
    cross = np.nonzero(phase <= -math.pi)[0]
    gm = -20.0 * math.log10(float(mag[cross[0]])) if cross.size else float("inf")
    return {"max_pole_radius": float(np.max(np.abs(z))), "min_damping": damping,
            "crossover_rad_s": float(w[i]), "phase_margin_deg": pm, "gain_margin_db": gm}


def rate_loop_worst_margins(period_s: float, taus_s=(0.025, 0.035), effectiveness=(0.7, 1.0, 1.3)) -> dict[str, float]:
    """The worst of :func:`rate_loop_margins` at ``period_s`` over the motor lags ``taus_s`` and the
    rotor effectiveness factors ``effectiveness``: the smallest margins and damping, the largest pole radius."""
    runs = [rate_loop_margins(period_s, tau, effectiveness=e) for tau in taus_s for e in effectiveness]
    worst = {k: min(r[k] for r in runs) for k in ("phase_margin_deg", "gain_margin_db", "min_damping")}
    worst["max_pole_radius"] = max(r["max_pole_radius"] for r in runs)
    return worst


JERK_M_S3 = 10.0  # jerk limit of the trajectory shaping (ArduCopter's PSC_JERK_XY is 5)


def shape_accel(dv: float, a: float, a_max: float, j_max: float, dt: float) -> float:
    """Next acceleration of a jerk-limited approach to a velocity error ``dv`` from acceleration ``a``.

    The acceleration aims at ``sign(dv) min(a_max, sqrt(2 j_max |dv|))`` (so
    it reaches zero just as the velocity error does) and moves towards it at
    no more than ``j_max``. Integrate the velocity with the returned value.
    """
    if dt <= 0.0:
        return a
    if abs(dv) < j_max * dt * dt and abs(a) < j_max * dt:
        return dv / dt  # close enough: land exactly on the target velocity
    a_des = math.sqrt(2.0 * j_max * abs(dv))
    if a_des > a_max:
        a_des = a_max
    if dv < 0.0:
        a_des = -a_des
    da = a_des - a
    lim = j_max * dt
    if da > lim:
        da = lim
    elif da < -lim:
        da = -lim
    return a + da


def sqrt_controller(error: float, p: float, accel_max: float) -> float:
    """ArduPilot's sqrt controller: linear P near zero, constant deceleration beyond."""
    if accel_max <= 0.0 or p <= 0.0:
        return error * p
    linear = accel_max / (p * p)
    if error > linear:
        return math.sqrt(2.0 * accel_max * (error - 0.5 * linear))
    if error < -linear:
        return -math.sqrt(2.0 * accel_max * (-error - 0.5 * linear))
    return error * p


class Gains:
    """Controller gains in SI units (see the module docstring for their meaning)."""

    __slots__ = ("pos_xy_p", "vel_xy_p", "vel_xy_i", "pos_z_p", "vel_z_p", "vel_z_i",
                 "ang_roll_p", "ang_pitch_p", "ang_yaw_p", "rate_roll_p", "rate_pitch_p", "rate_yaw_p", "rate_motor_fb",
                 "accel_xy_max", "accel_z_max", "yaw_rate_max")

    def __init__(self):
        self.pos_xy_p = 1.5  # 1/s
        self.vel_xy_p = 4.0  # 1/s
        self.vel_xy_i = 1.0  # 1/s^2
        self.pos_z_p = 1.0  # 1/s
        self.vel_z_p = 4.0  # 1/s
        self.vel_z_i = 2.0  # 1/s^2
        self.ang_roll_p = 5.5  # 1/s
        self.ang_pitch_p = 5.5  # 1/s
        self.ang_yaw_p = 2.0  # 1/s
        self.rate_roll_p = 18.0  # 1/s
        self.rate_pitch_p = 18.0  # 1/s
        self.rate_yaw_p = 8.0  # 1/s
        self.rate_motor_fb = 0.23  # 1
        self.accel_xy_max = 5.0  # m/s^2, position correction shaping
        self.accel_z_max = 2.5  # m/s^2
        self.yaw_rate_max = math.radians(90.0)


class CascadedController:
    """The cascade for one vehicle; call :meth:`update` once per period."""

    def __init__(self, mass_kg: float, max_thrust_per_rotor_n: float, arm_length_m: float,
                 torque_per_thrust_m: float, inertia_kg_m2, motor_time_constant_s: float, period_s: float):
        self.m = float(mass_kg)
        self.tmax = float(max_thrust_per_rotor_n)
        self.arm_xy = float(arm_length_m) / math.sqrt(2.0)  # rotor offset along body x and y
        self.k_yaw = float(torque_per_thrust_m)
        self.ixx, self.iyy, self.izz = (float(v) for v in inertia_kg_m2)
        self.dt = float(period_s)
        self.motor_a = math.exp(-self.dt / float(motor_time_constant_s))
        self.hover_cmd = self.m * G / (4.0 * self.tmax)
        self.thrust_max_total = 4.0 * self.tmax
        self.gains = Gains()
        # Rotor states (normalised thrust), predicted from the commands sent.
        self.motor_state = [0.0, 0.0, 0.0, 0.0]
        # Mean of a rotor's state over one period = cmd + (state0 - cmd) * c.
        self.motor_mean_c = float(motor_time_constant_s) / self.dt * (1.0 - self.motor_a)
        self.thrust_mean_prev = 0.0  # N, all rotors, over the last period
        self.dob_alpha = 1.0 - math.exp(-self.dt / 0.06)  # disturbance observer, 60 ms low-pass
        self.ff_lead = 0.1  # s, lead of the acceleration feed-forward (attitude response lag)
        self.ff_lead_max = 1.5  # m/s^2, bound of the lead term
        self.aff_prev = (0.0, 0.0, 0.0)
        self.reset()
        # Diagnostics of the last update.
        self.tilt_limited = False
        self.last_accel_cmd = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Clear the integrators (on the ground, on arming)."""
        self.i_x = 0.0
        self.i_y = 0.0
        self.i_z = 0.0
        self.d_x = 0.0
        self.d_y = 0.0
        self.d_z = 0.0

    def idle(self, cmd: float) -> tuple[float, float, float, float]:
        """All four motors at one command (disarmed 0, armed ground idle); keeps the lag model in step."""
        out = (cmd, cmd, cmd, cmd)
        self._advance_motors(out)
        return out

    def _advance_motors(self, out) -> None:
        a = self.motor_a
        b = 1.0 - a
        ms = self.motor_state
        c = self.motor_mean_c
        self.thrust_mean_prev = self.tmax * ((1.0 - c) * (out[0] + out[1] + out[2] + out[3])
                                             + c * (ms[0] + ms[1] + ms[2] + ms[3]))
        ms[0] = a * ms[0] + b * out[0]
        ms[1] = a * ms[1] + b * out[1]
        ms[2] = a * ms[2] + b * out[2]
        ms[3] = a * ms[3] + b * out[3]

    def update(self, pos, vel, quat, omega, p_t, v_ff, a_ff, yaw_t: float, yaw_rate_ff: float,
               speed_xy_max: float, speed_up_max: float, speed_dn_max: float,
               angle_max_rad: float, integrate: bool = True,
               specific_force=None) -> tuple[float, float, float, float]:
        """One period of the whole cascade; all vectors are 3-tuples/lists of floats (world ENU).

        ``p_t``/``v_ff``/``a_ff``: position target and its velocity and
        acceleration feed-forward; ``speed_*_max`` bound the velocity command
        (position correction included). Returns four motor commands in [0, 1].
        """
        gn = self.gains
        dt = self.dt
        px, py, pz = pos
        vx, vy, vz = vel
        # ---- current attitude (rotation matrix world_from_body from the quaternion)
        qw, qx, qy, qz = quat
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        # ---- disturbance observer: measured minus modelled acceleration
        # The accelerometer reads (thrust + drag + wind) / m in the body; the
        # thrust of the last period is known from the rotor model, so the
        # rest, rotated to the world, is the external acceleration (drag,
        # gusts). It is low-passed and subtracted from the command.
        if specific_force is not None and integrate:
            fx, fy, fz_b = specific_force
            fz_b -= self.thrust_mean_prev / self.m
            k = self.dob_alpha
            self.d_x += k * ((r00 * fx + r01 * fy + r02 * fz_b) - self.d_x)
            self.d_y += k * ((r10 * fx + r11 * fy + r12 * fz_b) - self.d_y)
            self.d_z += k * ((r20 * fx + r21 * fy + r22 * fz_b) - self.d_z)
        elif not integrate:
            self.d_x = self.d_y = self.d_z = 0.0
        # ---- position -> velocity (horizontal: along the error vector, so the limit is a circle)
        ex = p_t[0] - px
        ey = p_t[1] - py
        e = math.sqrt(ex * ex + ey * ey)
        if e > 1e-9:
            s = sqrt_controller(e, gn.pos_xy_p, gn.accel_xy_max) / e
            cvx = v_ff[0] + ex * s
            cvy = v_ff[1] + ey * s
        else:
            cvx = v_ff[0]
            cvy = v_ff[1]
        sp = math.sqrt(cvx * cvx + cvy * cvy)
        if sp > speed_xy_max > 0.0:
            k = speed_xy_max / sp
            cvx *= k
            cvy *= k
        cvz = v_ff[2] + sqrt_controller(p_t[2] - pz, gn.pos_z_p, gn.accel_z_max)
        if cvz > speed_up_max:
            cvz = speed_up_max
        elif cvz < -speed_dn_max:
            cvz = -speed_dn_max
        # ---- velocity -> acceleration
        evx = cvx - vx
        evy = cvy - vy
        evz = cvz - vz
        # Acceleration feed-forward with a lead of the attitude lag: the tilt
        # reaches the commanded value ~0.1 s late, so aim the feed-forward
        # that far ahead (jerk x lead, bounded).
        afx, afy, afz = a_ff
        p0 = self.aff_prev
        self.aff_prev = (afx, afy, afz)
        k = self.ff_lead / dt
        lim = self.ff_lead_max
        jx = (afx - p0[0]) * k
        jy = (afy - p0[1]) * k
        jz = (afz - p0[2]) * k
        afx += lim if jx > lim else (-lim if jx < -lim else jx)
        afy += lim if jy > lim else (-lim if jy < -lim else jy)
        afz += lim if jz > lim else (-lim if jz < -lim else jz)
        ax = afx + gn.vel_xy_p * evx + self.i_x - self.d_x
        ay = afy + gn.vel_xy_p * evy + self.i_y - self.d_y
        az0 = afz + gn.vel_z_p * evz + self.i_z - self.d_z
        az = az0
        # Vertical first: thrust between 0.2 g (at most 0.8 g downwards) and 95 % of the maximum.
        fmax = self.thrust_max_total / self.m
        if az < -0.8 * G:
            az = -0.8 * G
        fz = G + az
        if fz > 0.95 * fmax:
            fz = 0.95 * fmax
            az = fz - G
        z_limited = az != az0
        # Horizontal: lean angle limit and remaining thrust.
        ah_max = fz * math.tan(angle_max_rad)
        rest = fmax * fmax - fz * fz
        if rest < ah_max * ah_max:
            ah_max = math.sqrt(max(rest, 0.0))
        ah = math.sqrt(ax * ax + ay * ay)
        tilt_limited = ah > ah_max
        if tilt_limited:
            k = ah_max / ah
            ax *= k
            ay *= k
        self.tilt_limited = tilt_limited
        self.last_accel_cmd = (ax, ay, az)
        if integrate:
            ix = self.i_x + gn.vel_xy_i * evx * dt
            iy = self.i_y + gn.vel_xy_i * evy * dt
            # Anti-windup: integrate horizontally only while the integrator
            # does not push further into the tilt limit.
            if not tilt_limited or (ix * ix + iy * iy) < (self.i_x * self.i_x + self.i_y * self.i_y):
                ilim = 0.8 * ah_max
                im = math.sqrt(ix * ix + iy * iy)
                if im > ilim:
                    ix *= ilim / im
                    iy *= ilim / im
                self.i_x = ix
                self.i_y = iy
            iz = self.i_z + gn.vel_z_i * evz * dt
            if not z_limited or abs(iz) < abs(self.i_z):
                self.i_z = max(-4.0, min(4.0, iz))
        # ---- thrust vector -> desired body z axis
        fn = math.sqrt(ax * ax + ay * ay + fz * fz)
        zdx = ax / fn
        zdy = ay / fn
        zdz = fz / fn
        # Collective along the current body z axis.
        thrust = self.m * (ax * r02 + ay * r12 + fz * r22)
        if thrust < 0.0:
            thrust = 0.0
        # Desired z axis in the body frame: zb = R^T zd.
        bx = r00 * zdx + r10 * zdy + r20 * zdz
        by = r01 * zdx + r11 * zdy + r21 * zdz
        bz = r02 * zdx + r12 * zdy + r22 * zdz
        # Tilt error: rotation axis (0,0,1) x zb = (-by, bx, 0), angle acos(bz).
        sn = math.sqrt(bx * bx + by * by)
        if sn > 1e-9:
            ang = math.atan2(sn, bz) / sn
            etx = -by * ang
            ety = bx * ang
        else:
            etx = ety = 0.0
        # Yaw error (heading of the body x axis in the world).
        yaw = math.atan2(r10, r00)
        eyaw = (yaw_t - yaw + math.pi) % (2.0 * math.pi) - math.pi
        wz_world = gn.ang_yaw_p * eyaw + yaw_rate_ff
        ymax = gn.yaw_rate_max
        if wz_world > ymax:
            wz_world = ymax
        elif wz_world < -ymax:
            wz_world = -ymax
        # ---- attitude -> body rates (yaw rate about world z expressed in the body)
        wdx = gn.ang_roll_p * etx + r20 * wz_world
        wdy = gn.ang_pitch_p * ety + r21 * wz_world
        wdz = r22 * wz_world
        # ---- rates -> angular acceleration, with motor-state feedback
        ms = self.motor_state
        tm = self.tmax
        arm = self.arm_xy
        m1, m2, m3, m4 = ms
        alpha_mx = arm * tm * (-m1 + m2 + m3 - m4) / self.ixx
        alpha_my = arm * tm * (-m1 + m2 - m3 + m4) / self.iyy
        wx, wy, wz = omega
        kmf = gn.rate_motor_fb
        alx = gn.rate_roll_p * (wdx - wx) - kmf * alpha_mx
        aly = gn.rate_pitch_p * (wdy - wy) - kmf * alpha_my
        alz = gn.rate_yaw_p * (wdz - wz)
        # Torques (gyroscopic term w x Iw included; it is cheap).
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        tx = ixx * alx - (iyy - izz) * wy * wz
        ty = iyy * aly - (izz - ixx) * wz * wx
        tz = izz * alz - (ixx - iyy) * wx * wy
        # ---- mixer (normalised commands)
        r = tx / (4.0 * arm * tm)
        p = ty / (4.0 * arm * tm)
        yv = tz / (4.0 * self.k_yaw * tm)
        c = thrust / (4.0 * tm)
        rp1 = -r - p
        rp2 = r + p
        rp3 = r - p
        rp4 = -r + p
        hi = max(rp1, rp2, rp3, rp4)
        lo = min(rp1, rp2, rp3, rp4)
        span = hi - lo
        if span > 1.0:
            k = 1.0 / span
            rp1 *= k
            rp2 *= k
            rp3 *= k
            rp4 *= k
            hi *= k
            lo *= k
        # Collective shifted (if needed) so the roll/pitch differential fits.
        if c + hi > 1.0:
            c = 1.0 - hi
        if c + lo < 0.0:
            c = -lo
        o1 = c + rp1
        o2 = c + rp2
        o3 = c + rp3
        o4 = c + rp4
        # Yaw: +yv on motors 3, 4 and -yv on 1, 2, within the headroom left.
        if yv > 0.0:
            room = min(1.0 - o3, 1.0 - o4, o1, o2)
            if yv > room:
                yv = room if room > 0.0 else 0.0
        elif yv < 0.0:
            room = min(o3, o4, 1.0 - o1, 1.0 - o2)
            if -yv > room:
                yv = -room if room > 0.0 else 0.0
        o1 -= yv
        o2 -= yv
        o3 += yv
        o4 += yv
        out = (min(1.0, max(0.0, o1)), min(1.0, max(0.0, o2)), min(1.0, max(0.0, o3)), min(1.0, max(0.0, o4)))
        self._advance_motors(out)
        return out


class Track:
    """A straight segment from ``origin`` to ``dest`` flown by a moving target point.

    The point's speed along the segment follows a trapezoidal profile: it
    accelerates at ``accel`` from ``v_start`` up to the speed limit (the
    horizontal limit, or the climb/descent limit, whichever binds for the
    segment's direction) and brakes so that it arrives with ``v_end`` (0 for a
    stop). Its progress is slowed while the vehicle lags behind (see
    :meth:`advance`), so a vehicle that cannot keep up (tilt limit, head
    wind) is not left with a growing position error.
    """

    __slots__ = ("ox", "oy", "oz", "dx", "dy", "dz", "ux", "uy", "uz", "length", "vmax", "amax",
                 "v_end", "s", "sd", "sdd", "jerk", "done")

    def __init__(self, origin, dest, speed_xy: float, speed_up: float, speed_dn: float,
                 accel_xy: float, accel_z: float, v_start: float = 0.0, v_end: float = 0.0,
                 jerk: float = JERK_M_S3):
        self.ox, self.oy, self.oz = (float(v) for v in origin)
        self.dx, self.dy, self.dz = (float(v) for v in dest)
        ex = self.dx - self.ox
        ey = self.dy - self.oy
        ez = self.dz - self.oz
        length = math.sqrt(ex * ex + ey * ey + ez * ez)
        self.length = length
        if length > 1e-9:
            self.ux, self.uy, self.uz = ex / length, ey / length, ez / length
        else:
            self.ux = self.uy = self.uz = 0.0
        h = math.sqrt(self.ux * self.ux + self.uy * self.uy)
        vmax = 1e9
        amax = 1e9
        if h > 1e-6:
            vmax = speed_xy / h
            amax = accel_xy / h
        if self.uz > 1e-6:
            vmax = min(vmax, speed_up / self.uz)
        elif self.uz < -1e-6:
            vmax = min(vmax, speed_dn / -self.uz)
        if abs(self.uz) > 1e-6:
            amax = min(amax, accel_z / abs(self.uz))
        self.vmax = max(vmax, 0.05)
        self.amax = max(amax, 0.1)
        self.v_end = min(max(v_end, 0.0), self.vmax)
        self.s = 0.0
        self.sd = min(max(v_start, 0.0), self.vmax)
        self.sdd = 0.0
        self.jerk = max(jerk, 0.5)
        self.done = length <= 1e-9

    def point(self):
        s = self.s
        return (self.ox + self.ux * s, self.oy + self.uy * s, self.oz + self.uz * s)

    def advance(self, dt: float, pos, vel=None, kp: float = 1.0):
        """Move the target point by one period; returns (position, velocity ff, acceleration ff).

        With ``vel`` given, time along the profile is slowed when the vehicle
        falls behind (ArduCopter's track scaler: 0.05 + (v_vehicle -
        Kp * lag) / v_target, clipped to [0, 1]), so a tilt- or thrust-limited
        vehicle is not left with a position error it then overshoots.
        """
        if self.done:
            return (self.dx, self.dy, self.dz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        remaining = self.length - self.s
        # Braking curve, shortened by the distance the jerk limit costs.
        rem = remaining - self.sd * self.amax / (2.0 * self.jerk)
        v_des = math.sqrt(self.v_end * self.v_end + 2.0 * self.amax * (rem if rem > 0.0 else 0.0))
        if v_des > self.vmax:
            v_des = self.vmax
        ux, uy, uz = self.ux, self.uy, self.uz
        sd0 = self.sd
        scale = 1.0
        if vel is not None:
            s_vehicle = (pos[0] - self.ox) * ux + (pos[1] - self.oy) * uy + (pos[2] - self.oz) * uz
            lag = self.s - s_vehicle
            if sd0 > 0.1 and lag > 0.0:
                v_along = vel[0] * ux + vel[1] * uy + vel[2] * uz
                scale = 0.05 + (v_along - kp * lag) / sd0
                scale = 0.0 if scale < 0.0 else (1.0 if scale > 1.0 else scale)
        dts = dt * scale
        sdd0 = self.sdd
        sdd = shape_accel(v_des - sd0, sdd0, self.amax, self.jerk, dts)
        sd = sd0 + sdd * dts
        if sd < 0.0:
            sd = 0.0
            sdd = 0.0
        elif sd > self.vmax:
            sd = self.vmax
            sdd = 0.0
        self.sdd = sdd
        s = self.s + 0.5 * (sd0 + sd) * dts
        if s >= self.length or (sd <= 1e-3 and remaining < 1e-3):
            self.s = self.length
            self.sd = self.v_end
            self.done = True
            ve = self.v_end * scale
            return (self.dx, self.dy, self.dz), (ux * ve, uy * ve, uz * ve), (0.0, 0.0, 0.0)
        self.s = s
        self.sd = sd
        acc = sdd * scale
        vs = sd * scale
        return ((self.ox + ux * s, self.oy + uy * s, self.oz + uz * s),
                (ux * vs, uy * vs, uz * vs), (ux * acc, uy * acc, uz * acc))
