"""The world's physics core: MuJoCo stepping, drag and wind, battery, targets.

Pure of any bus or renderer: :class:`Physics` takes actuator commands and
returns vehicle states, so it is used by the world server and, unchanged, by
tests and tools that fly a UAV without the bus. Everything random draws from
seeded generators (wind gusts and random_waypoints goals from the world's, the
other target motion models from one per target, see :class:`TargetMover`), so a
run is a function of its scenario and seed.

Tick structure (one sync period of ``sc.period_ns``):
  1. the commands received for tick k are written into ``data.ctrl``;
  2. drag and wind forces are set from the state at the start of the tick;
  3. ``mj_step`` runs ``sc.substeps`` physics steps in C (motor lag included);
  4. battery, gimbal and targets advance by one period.
"""

from __future__ import annotations

import hashlib
import math

import mujoco
import numpy as np

from shared import messages as m
from shared.scenario import Scenario, Target, TargetMotion
from shared.scene import build_mjcf, target_body, uav_body

GRAVITY = np.array([0.0, 0.0, -9.81])
AIR_DENSITY = 1.225  # kg/m^3
PROP_DIAMETER_M = 0.254  # 10 inch
FIGURE_OF_MERIT = 0.7  # rotor aerodynamic efficiency in hover (momentum theory)
MOTOR_ESC_EFFICIENCY = 0.8
AVIONICS_POWER_W = 6.0
CELL_INTERNAL_RESISTANCE_OHM = 0.008
GIMBAL_RATE_RAD_S = 1.5
GIMBAL_MAX_RAD = 1.5


_OCV_SOC = np.array([0.0, 0.1, 0.2, 0.8, 1.0])
_OCV_V = np.array([3.3, 3.6, 3.7, 3.95, 4.2])


_OCV_POINTS = tuple(zip(_OCV_SOC.tolist(), _OCV_V.tolist()))


def cell_open_circuit_v(soc: float) -> float:
    """LiPo open-circuit cell voltage against state of charge (piecewise linear, clamped to the table).

    Plain floats (the world's per-tick path), the same arithmetic as ``np.interp``: on a knot its
    value, between knots ``slope * (soc - x0) + y0``.
    """
    x0, y0 = _OCV_POINTS[0]
    if soc <= x0:
        return y0
    for x1, y1 in _OCV_POINTS[1:]:
        if soc < x1:
            return y0 if soc == x0 else (y1 - y0) / (x1 - x0) * (soc - x0) + y0
        x0, y0 = x1, y1
    return y0


GOAL_REACHED_M = 0.5  # a target heads for its next goal within this distance of the current one [m]


class TargetMover:
    """One target's scripted ground motion (``Target.motion``), advanced once per tick.

    Random draws: ``random_waypoints`` goals come from the world's generator (as they
    always have, so existing runs keep their paths); every other draw (speeds from
    ``speed_range_m_s``, turns, stop-and-go durations and goals) from the target's own
    generator seeded with (seed, 1, index), so one target's model does not change
    another's path. Positions are world ENU [m] with z = 0, headings counter-clockwise
    from East [rad].
    """

    def __init__(self, t: Target, index: int, world_rng: np.random.Generator, seed: int):
        self.t = t
        self.world_rng = world_rng
        self.rng = np.random.Generator(np.random.PCG64([seed, 1, index]))
        self.wp_index = 0
        self.final = False  # 'waypoints' without loop: heading for the last one, then it stays
        self.walking = True  # 'stop_and_go' phase
        self.phase_left_s = self._draw(t.walk_s) if t.motion == TargetMotion.STOP_AND_GO else math.inf
        self.speed = self._leg_speed()
        self.goal = self._first_goal()
        self.waited_s = 0.0

    def _draw(self, lo_hi: tuple[float, float]) -> float:
        return float(self.rng.uniform(*lo_hi))

    def _leg_speed(self) -> float:
        r = self.t.speed_range_m_s
        return self.t.speed_m_s if r is None else self._draw(r)

    def _random_goal(self, rng: np.random.Generator) -> np.ndarray:
        (x0, y0), (x1, y1) = self.t.area_m
        return np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), 0.0])

    def _first_goal(self) -> np.ndarray | None:
        m = self.t.motion
        if m == TargetMotion.RANDOM_WAYPOINTS:
            return self._random_goal(self.world_rng)
        if self.t.waypoints_m and m in (TargetMotion.WAYPOINTS, TargetMotion.STOP_AND_GO):
            return np.array([*self.t.waypoints_m[0], 0.0])
        if m == TargetMotion.STOP_AND_GO:
            return self._random_goal(self.rng)
        return None

    def _next_goal(self) -> np.ndarray | None:
        m = self.t.motion
        if m == TargetMotion.RANDOM_WAYPOINTS:
            return self._random_goal(self.world_rng)
        if self.t.waypoints_m:
            self.wp_index += 1
            if self.wp_index >= len(self.t.waypoints_m):
                if m == TargetMotion.WAYPOINTS and not self.t.loop:
                    self.final = True
                    self.wp_index -= 1
                    return self.goal
                self.wp_index = 0
            return np.array([*self.t.waypoints_m[self.wp_index], 0.0])
        return self._random_goal(self.rng)

    def initial_heading(self) -> float:
        if self.t.motion == TargetMotion.RANDOM_TURNS:
            return float(self.rng.uniform(-math.pi, math.pi))
        return 0.0

    def step(self, pos: np.ndarray, heading: float, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(position, velocity, heading) after ``dt`` [s] from ``pos`` / ``heading``."""
        t = self.t
        zero = np.zeros(3)
        if t.motion == TargetMotion.STILL or (t.speed_m_s == 0 and t.speed_range_m_s is None):
            return pos, zero, heading
        if self.waited_s < t.start_s:
            self.waited_s += dt
            return pos, zero, heading
        if t.motion == TargetMotion.RANDOM_TURNS:
            return self._turn_step(pos, heading, dt)
        if t.motion == TargetMotion.STOP_AND_GO:
            self.phase_left_s -= dt
            if self.phase_left_s <= 0:
                self.walking = not self.walking
                self.phase_left_s += self._draw(t.walk_s if self.walking else t.stand_s)
                if self.walking:
                    self.speed = self._leg_speed()
            if not self.walking:
                return pos, zero, heading
        delta = self.goal - pos
        dist = float(np.linalg.norm(delta))
        if dist < GOAL_REACHED_M and not self.final:
            self.goal = self._next_goal()
            if t.motion != TargetMotion.STOP_AND_GO and not self.final:
                self.speed = self._leg_speed()
            delta = self.goal - pos
            dist = float(np.linalg.norm(delta))
        if self.final and dist <= 1e-9:
            return pos, zero, heading
        v = delta / max(dist, 1e-9) * min(self.speed, dist / dt)
        if dist > 1e-9:
            heading = math.atan2(v[1], v[0])
        return pos + v * dt, v, heading

    def _turn_step(self, pos: np.ndarray, heading: float, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
        t = self.t
        heading += t.heading_noise_rad_per_sqrt_s * math.sqrt(dt) * float(self.rng.standard_normal())
        v = self.speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        nxt = pos + v * dt
        (x0, y0), (x1, y1) = t.area_m
        if not x0 <= nxt[0] <= x1 and (nxt[0] - pos[0]) * (nxt[0] - 0.5 * (x0 + x1)) > 0:
            heading = math.pi - heading  # reflect off the x edge
        if not y0 <= nxt[1] <= y1 and (nxt[1] - pos[1]) * (nxt[1] - 0.5 * (y0 + y1)) > 0:
            heading = -heading
        heading = (heading + math.pi) % (2 * math.pi) - math.pi
        v = self.speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        return pos + v * dt, v, heading



class Physics:
    def __init__(self, sc: Scenario):
        self.sc = sc
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(sc))
        self.data = mujoco.MjData(self.model)
        self.n = sc.uavs.count
        self.period_s = sc.period_s
        self.rng = np.random.Generator(np.random.PCG64(sc.seed))
        mdl = self.model
        self.body_ids = np.array([mdl.body(uav_body(i)).id for i in range(1, self.n + 1)])
        jids = [mdl.joint(f"{uav_body(i)}_free").id for i in range(1, self.n + 1)]
        self.qadr = np.array([mdl.jnt_qposadr[j] for j in jids])
        self.vadr = np.array([mdl.jnt_dofadr[j] for j in jids])
        self._vlin = self.vadr[:, None] + np.arange(3)
        self._vang = self.vadr[:, None] + np.arange(3, 6)
        self.act_ids = np.array(
            [[mdl.actuator(f"{uav_body(i)}_m{k}").id for k in range(1, 5)] for i in range(1, self.n + 1)]
        )
        self._act_ids_list = self.act_ids.tolist()
        self._adr_list = list(zip(self.qadr.tolist(), self.vadr.tolist()))
        self.ground_geom = mdl.geom("ground").id
        geom_uav = np.full(mdl.ngeom, -1, dtype=np.int64)
        for idx, bid in enumerate(self.body_ids):
            geom_uav[mdl.geom_bodyid == bid] = idx
        self.geom_uav = geom_uav
        self.target_mocap = [
            mdl.body_mocapid[mdl.body(target_body(j)).id] for j in range(1, len(sc.targets) + 1)
        ]
        af = sc.uavs.airframe
        self.tmax = af.max_thrust_per_rotor_n
        self.drag_c = af.drag_coefficient
        self.capacity_j = af.battery_capacity_wh * 3600.0
        self.cells = af.battery_cells
        self.energy_j = np.full(self.n, self.capacity_j)
        for i, soc in enumerate(sc.uavs.battery_initial[:self.n]):
            self.energy_j[i] = soc * self.capacity_j
        self.current_a = np.zeros(self.n)
        # Ground crew (uavs.battery_swap_s): time each UAV has stood disarmed at its launch point.
        self.home_xy = np.array(sc.start_positions(), dtype=float).reshape(self.n, 2)
        self.parked_s = np.zeros(self.n)
        self.flown = np.zeros(self.n, dtype=bool)  # airborne since its last battery swap (or the start)
        self.swaps: list[dict] = []  # {uav_id, sim_time_s, soc_before}, in order
        self.energy_drawn_j = np.zeros(self.n)  # over every battery flown, swaps included
        self.voltage_v = np.array([self.cells * cell_open_circuit_v(e / self.capacity_j) for e in self.energy_j])
        self.gimbal = np.zeros(self.n)
        self.gimbal_cmd = np.zeros(self.n)
        self.lost = np.zeros(self.n, dtype=bool)
        self.on_ground = np.ones(self.n, dtype=bool)
        # Wind: mean + first-order Gauss-Markov gust per UAV.
        self.wind_mean = np.array(sc.wind.mean_m_s)
        self.gust = np.zeros((self.n, 3))
        # Targets: kinematic, scripted (see TargetMover).
        self.target_pos = np.array([[t.start_m[0], t.start_m[1], 0.0] for t in sc.targets]).reshape(-1, 3)
        self.target_vel = np.zeros_like(self.target_pos)
        self.target_heading = np.zeros(len(sc.targets))
        self.target_walked_m = np.zeros(len(sc.targets))
        self.target_movers = [TargetMover(t, j, self.rng, sc.seed) for j, t in enumerate(sc.targets)]
        for j, mover in enumerate(self.target_movers):
            self.target_heading[j] = mover.initial_heading()
        self.v_start = np.zeros((self.n, 3))
        self.accel_world = np.zeros((self.n, 3))
        mujoco.mj_forward(self.model, self.data)
        self._update_contacts()

    # ----- inputs -----
    def apply(self, uav_id: int, motors, gimbal_pitch_rad: float) -> None:
        """One UAV's motor commands (0..1, quad-X order) and gimbal pitch; see :meth:`apply_all`."""
        self.apply_all({uav_id: (motors, gimbal_pitch_rad)})

    def apply_all(self, commands: dict[int, tuple[tuple[float, float, float, float], float]]) -> None:
        """Every UAV's (motors, gimbal pitch) at once.

        Non-finite or malformed commands raise ValueError naming the UAVs (and none is
        applied): a non-finite control would make MuJoCo reset every actuator of every UAV.
        Plain Python over the few UAVs, one numpy write each for the motors and the gimbals
        (numpy on arrays of 9 costs more per call than the arithmetic).
        """
        if not commands:
            return
        bad = []
        rows = []
        for uid, (motors, gimbal) in commands.items():
            try:
                mo = [float(v) for v in motors]
                g = float(gimbal)
            except (TypeError, ValueError):
                mo, g = [], math.nan
            if len(mo) != 4 or not (all(map(math.isfinite, mo)) and math.isfinite(g)):
                bad.append(int(uid))
            else:
                rows.append((int(uid) - 1, mo, g))
        if bad:
            raise ValueError(f"UAVs {bad}: actuator commands must be 4 finite values")
        lost = self.lost
        act_ids = self._act_ids_list
        sel: list[int] = []
        vals: list[float] = []
        gsel: list[int] = []
        gvals: list[float] = []
        for i, mo, g in rows:
            if lost[i]:
                continue
            sel.extend(act_ids[i])
            vals.extend(0.0 if v < 0.0 else (1.0 if v > 1.0 else v) for v in mo)
            gsel.append(i)
            gvals.append(0.0 if g < 0.0 else (GIMBAL_MAX_RAD if g > GIMBAL_MAX_RAD else g))
        self.data.ctrl[sel] = vals
        self.gimbal_cmd[gsel] = gvals

    def mark_lost(self, uav_id: int) -> None:
        """A dropped participant's UAV: motors stop and it stays down."""
        i = uav_id - 1
        self.lost[i] = True
        self.data.ctrl[self.act_ids[i]] = 0.0

    # ----- stepping -----
    def step_tick(self) -> None:
        d = self.data
        dt = self.period_s
        vel = d.qvel[self._vlin]
        # Gusts: exact discretisation of a first-order Gauss-Markov process.
        tau = self.sc.wind.gust_time_constant_s
        phi = math.exp(-dt / tau)
        sigma = self.sc.wind.gust_std_m_s
        self.gust = phi * self.gust + sigma * math.sqrt(1 - phi * phi) * self.rng.standard_normal((self.n, 3))
        air = vel - (self.wind_mean + self.gust)
        speed = np.linalg.norm(air, axis=1, keepdims=True)
        # A vehicle standing on the ground is held by it: no aerodynamic drag then
        # (otherwise a strong mean wind would push parked UAVs over).
        airborne = (~self.on_ground)[:, None]
        d.xfrc_applied[self.body_ids, 0:3] = -self.drag_c * speed * air * airborne
        self.v_start = vel
        mujoco.mj_step(self.model, d, nstep=self.sc.substeps)
        vel_end = d.qvel[self._vlin]
        self.accel_world = (vel_end - self.v_start) / dt
        self._update_battery(dt)
        step = GIMBAL_RATE_RAD_S * dt
        self.gimbal += np.clip(self.gimbal_cmd - self.gimbal, -step, step)
        self._update_targets(dt)
        self._update_contacts()

    def _update_battery(self, dt: float) -> None:
        """Electrical power from the rotor thrusts (momentum theory), the pack's current and voltage
        from its open-circuit voltage and internal resistance, and the energy drawn in one tick.
        Plain floats per UAV: numpy on arrays of a few UAVs costs more per call than the arithmetic."""
        act = self.data.act.tolist()
        tmax = self.tmax
        k_ideal = 1.0 / math.sqrt(2 * AIR_DENSITY * math.pi * (PROP_DIAMETER_M / 2) ** 2)
        k_elec = 1.0 / (FIGURE_OF_MERIT * MOTOR_ESC_EFFICIENCY)
        r = self.cells * CELL_INTERNAL_RESISTANCE_OHM
        cap = self.capacity_j
        energy = self.energy_j.tolist()
        lost = self.lost.tolist()
        cur = [0.0] * self.n
        volt = [0.0] * self.n
        drawn = [0.0] * self.n
        for i, ids in enumerate(self._act_ids_list):
            if lost[i]:
                p_elec = 0.0
            else:
                p_ideal = 0.0
                for a in ids:
                    t = act[a] * tmax
                    if t > 0.0:
                        p_ideal += t ** 1.5
                p_elec = p_ideal * k_ideal * k_elec + AVIONICS_POWER_W
            e = energy[i]
            ocv = self.cells * cell_open_circuit_v(e / cap)
            # P = V I with V = OCV - I R  ->  I = (OCV - sqrt(OCV^2 - 4 R P)) / (2 R)
            disc = ocv * ocv - 4 * r * p_elec
            c = (ocv - math.sqrt(disc if disc > 0.0 else 0.0)) / (2 * r)
            cur[i] = c
            volt[i] = ocv - c * r
            w = p_elec * dt
            drawn[i] = w if w < e else e
        self.current_a = np.array(cur)
        self.voltage_v = np.array(volt)
        d = np.array(drawn)
        self.energy_j = self.energy_j - d
        self.energy_drawn_j += d
        if self.sc.uavs.battery_swap_s is not None:
            self._swap_batteries(dt)

    SWAP_RADIUS_M = 3.0  # how close to its launch point a UAV must stand for the ground crew [m]

    def _swap_batteries(self, dt: float) -> None:
        """The ground crew: a UAV standing on the ground with its motors stopped (disarmed) within
        SWAP_RADIUS_M of its launch point for ``uavs.battery_swap_s`` after a flight gets a full
        battery (once per landing: the avionics' draw on the ground does not bring the crew back)."""
        self.flown |= ~self.on_ground
        pos = self.data.qpos[self.qadr[:, None] + np.arange(2)]
        stopped = np.all(self.data.ctrl[self.act_ids] <= 0.0, axis=1)
        parked = (self.on_ground & stopped & ~self.lost
                  & (np.hypot(*(pos - self.home_xy).T) <= self.SWAP_RADIUS_M))
        self.parked_s = np.where(parked, self.parked_s + dt, 0.0)
        due = (parked & self.flown & (self.parked_s >= self.sc.uavs.battery_swap_s - 1e-9)
               & (self.energy_j < 0.99 * self.capacity_j))
        for i in np.flatnonzero(due):
            self.swaps.append({"uav_id": int(i) + 1, "sim_time_s": None,
                               "soc_before": round(float(self.energy_j[i] / self.capacity_j), 4)})
            self.energy_j[i] = self.capacity_j
            self.parked_s[i] = 0.0
            self.flown[i] = False

    def _update_targets(self, dt: float) -> None:
        for j, mover in enumerate(self.target_movers):
            pos, vel, heading = mover.step(self.target_pos[j], self.target_heading[j], dt)
            self.target_walked_m[j] += float(np.linalg.norm(pos - self.target_pos[j]))
            self.target_pos[j] = pos
            self.target_vel[j] = vel
            self.target_heading[j] = heading
            self.data.mocap_pos[self.target_mocap[j]] = pos
            self.data.mocap_quat[self.target_mocap[j]] = (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))

    def gait_phase(self, j: int) -> float:
        """Target j's (0-based) gait phase [cycles, 0..1): distance walked / ``stride_m``, mod 1."""
        return float(self.target_walked_m[j] / self.sc.targets[j].stride_m % 1.0)

    def _update_contacts(self) -> None:
        d = self.data
        on = np.zeros(self.n, dtype=bool)
        if d.ncon:
            g = d.contact.geom[: d.ncon]
            other = np.where(g[:, 0] == self.ground_geom, g[:, 1], np.where(g[:, 1] == self.ground_geom, g[:, 0], -1))
            uav = self.geom_uav[other[other >= 0]]
            on[uav[uav >= 0]] = True
        self.on_ground = on

    # ----- outputs -----
    def position(self, uav_id: int) -> np.ndarray:
        a = self.qadr[uav_id - 1]
        return self.data.qpos[a:a + 3].copy()

    def uav_state(self, uav_id: int, tick: int, sim_time_ns: int, rx_pending: bool = False) -> m.UavState:
        i = uav_id - 1
        d = self.data
        a, v = self.qadr[i], self.vadr[i]
        q = d.qpos[a + 3:a + 7]
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, q)  # from qpos: xmat lags one substep behind after mj_step
        rot = rot.reshape(3, 3)
        f_body = rot.T @ (self.accel_world[i] - GRAVITY)
        # Built without validation: the world is the producer, every consumer validates what it decodes.
        return m.UavState.model_construct(
            uav_id=uav_id,
            tick=tick,
            sim_time_ns=sim_time_ns,
            position_m=tuple(d.qpos[a:a + 3].tolist()),
            velocity_m_s=tuple(d.qvel[v:v + 3].tolist()),
            quaternion_wxyz=tuple(q.tolist()),
            angular_velocity_rad_s=tuple(d.qvel[v + 3:v + 6].tolist()),
            specific_force_m_s2=tuple(f_body.tolist()),
            battery_voltage_v=float(self.voltage_v[i]),
            battery_current_a=float(self.current_a[i]),
            battery_remaining=float(min(1.0, max(0.0, self.energy_j[i] / self.capacity_j))),
            gimbal_pitch_rad=float(self.gimbal[i]),
            on_ground=bool(self.on_ground[i]),
            rx_pending=rx_pending,
        )

    def uav_states_fields(self, tick: int, sim_time_ns: int, rx_nodes: tuple[str, ...] | set[str]) -> list:
        """The positional fields of ``UavStates`` for every UAV.

        The world's hot path: building N pydantic models per tick costs more
        than the physics, and numpy on arrays of 9 more than plain floats. Field
        order is UavState's (checked by a test against :meth:`uav_state`);
        consumers validate what they decode.
        """
        d = self.data
        qpos = d.qpos.tolist()
        qvel = d.qvel.tolist()
        acc = self.accel_world.tolist()
        volt = self.voltage_v.tolist()
        cur = self.current_a.tolist()
        energy = self.energy_j.tolist()
        gimbal = self.gimbal.tolist()
        ground = self.on_ground.tolist()
        cap = self.capacity_j
        g = -float(GRAVITY[2])
        states = []
        for i, (a, v) in enumerate(self._adr_list):
            w, x, y, z = q = qpos[a + 3:a + 7]
            fx, fy, fz = acc[i]
            fz += g  # specific force = acceleration - gravity, in the world; then f_body = R^T f
            f_body = [
                (1 - 2 * (y * y + z * z)) * fx + 2 * (x * y + w * z) * fy + 2 * (x * z - w * y) * fz,
                2 * (x * y - w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z + w * x) * fz,
                2 * (x * z + w * y) * fx + 2 * (y * z - w * x) * fy + (1 - 2 * (x * x + y * y)) * fz,
            ]
            soc = energy[i] / cap
            soc = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
            uid = i + 1
            states.append([uid, tick, sim_time_ns, qpos[a:a + 3], qvel[v:v + 3], q, qvel[v + 3:v + 6], f_body,
                           volt[i], cur[i], soc, gimbal[i], ground[i], f"uav{uid}" in rx_nodes])
        return [tick, sim_time_ns, states]

    def target_truth(self, j: int, tick: int, sim_time_ns: int) -> m.TargetTruth:
        return m.TargetTruth(
            target_id=j + 1,
            tick=tick,
            sim_time_ns=sim_time_ns,
            position_m=tuple(self.target_pos[j].tolist()),
            velocity_m_s=tuple(self.target_vel[j].tolist()),
            heading_rad=float(self.target_heading[j]),
            gait_phase=self.gait_phase(j),
        )

    def digest_update(self, h: "hashlib._Hash") -> None:
        """Feed the full dynamic state into a running hash (the run's state_digest)."""
        d = self.data
        h.update(d.qpos.tobytes())
        h.update(d.qvel.tobytes())
        h.update(d.act.tobytes())
        h.update(self.energy_j.tobytes())
        h.update(self.gimbal.tobytes())
        h.update(self.target_pos.tobytes())
