"""The autopilot flying the real in-process MuJoCo physics (no bus, no MAVLink).

Each test builds a Scenario, a :class:`Physics` and one :class:`Autopilot`
per UAV, and runs the sync loop itself: ``uav_state -> Sensors -> step ->
apply -> step_tick``.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import pytest

from shared.geometry import enu_to_geodetic

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from services.uav_agent.autopilot import Autopilot, MissionItem, Sensors

NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
DO_CHANGE_SPEED, DO_MOUNT_CONTROL = 178, 205
REL_ALT_INT, GLOBAL_INT, LOCAL_NED, LOCAL_ENU, MISSION = 6, 5, 1, 4, 2



class Flight:
    """The sync loop for ``count`` UAVs; ``log[i]`` holds (t, position, velocity) of UAV i+1 per tick."""

    def __init__(self, count: int = 1, seed: int = 0, **scenario):
        from shared.scenario import Scenario
        from services.world.physics import Physics
        from services.uav_agent.agent import autopilot_config
        from services.uav_agent.autopilot import Autopilot

        self.sc = Scenario.model_validate({"uavs": {"count": count}, "seed": seed, "targets": [], **scenario})
        self.phys = Physics(self.sc)
        self.aps = [Autopilot(autopilot_config(self.sc, i)) for i in range(1, count + 1)]
        self.tick = 0
        self.t = 0.0
        self.log: list[list[tuple[float, np.ndarray, np.ndarray]]] = [[] for _ in self.aps]
        self.events: list[list[tuple[float, object]]] = [[] for _ in self.aps]
        self.step_s = 0.0
        self.steps = 0

    @property
    def ap(self) -> Autopilot:
        return self.aps[0]

    def run(self, seconds: float, until=None) -> bool:
        from services.uav_agent.agent import sensors_from_state

        for _ in range(int(round(seconds * 1e9 / self.sc.period_ns))):
            now = self.tick * self.sc.period_ns
            self.t = now / 1e9
            for i, ap in enumerate(self.aps, start=1):
                s = self.phys.uav_state(i, self.tick, now)
                sensors = sensors_from_state(s)
                t0 = time.perf_counter()
                motors, gimbal = ap.step(sensors)
                self.step_s += time.perf_counter() - t0
                self.steps += 1
                self.phys.apply(i, motors, gimbal)
                self.log[i - 1].append((self.t, sensors.position_m, sensors.velocity_m_s))
                for e in ap.events:
                    self.events[i - 1].append((self.t, e))
                ap.events.clear()
            self.phys.step_tick()
            self.tick += 1
            if until is not None and until():
                return True
        return False

    def positions(self, uav: int = 1, since: float = 0.0) -> np.ndarray:
        return np.array([p for t, p, _ in self.log[uav - 1] if t >= since])

    def velocities(self, uav: int = 1, since: float = 0.0) -> np.ndarray:
        return np.array([v for t, _, v in self.log[uav - 1] if t >= since])

    def texts(self, uav: int = 1) -> list[str]:
        return [e.text for _, e in self.events[uav - 1] if e.kind == "statustext"]

    def seqs(self, kind: str, uav: int = 1) -> list[int]:
        return [e.seq for _, e in self.events[uav - 1] if e.kind == kind]

    def take_off(self, alt: float = 10.0, settle_s: float = 10.0, ap: Autopilot | None = None) -> None:
        from services.uav_agent.autopilot import ACCEPTED, Mode

        ap = ap or self.ap
        if self.t < 1.2:
            self.run(1.2 - self.t)
        assert ap.set_mode(Mode.GUIDED) == (ACCEPTED, "")
        assert ap.arm() == (ACCEPTED, "")
        assert ap.takeoff(alt) == (ACCEPTED, "")
        self.run(settle_s)

    def latlon(self, x: float, y: float) -> tuple[int, int]:
        h = self.sc.home
        lat, lon, _ = enu_to_geodetic(x, y, 0.0, h.lat_deg, h.lon_deg, h.alt_m)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def home_item(self) -> MissionItem:
        from services.uav_agent.autopilot import MissionItem

        h = self.sc.home
        return MissionItem(0, 0, NAV_WAYPOINT, x=int(round(h.lat_deg * 1e7)), y=int(round(h.lon_deg * 1e7)),
                           z=h.alt_m)


def square_mission(f: Flight, side: float = 40.0, alt: float = 10.0, hold: float = 5.0):
    from services.uav_agent.autopilot import MissionItem

    items = [f.home_item(), MissionItem(1, REL_ALT_INT, NAV_TAKEOFF, z=alt)]
    corners = [(side, 0.0), (side, side), (0.0, side), (0.0, 0.0)]
    for x, y in corners:
        lat, lon = f.latlon(x, y)
        items.append(MissionItem(len(items), REL_ALT_INT, NAV_WAYPOINT, param1=hold, x=lat, y=lon, z=alt))
    items.append(MissionItem(len(items), REL_ALT_INT, NAV_LAND))
    return items, corners


def fly_mission(f: Flight, items, seconds: float = 150.0) -> None:
    """Upload ``items``, arm in GUIDED, start the mission (AUTO) and fly until the vehicle disarms."""
    from services.uav_agent.autopilot import ACCEPTED, Mode

    ap = f.ap
    assert ap.set_mission(items) == (ACCEPTED, "")
    f.run(1.2)
    assert ap.set_mode(Mode.GUIDED) == (ACCEPTED, "")
    assert ap.arm() == (ACCEPTED, "")
    assert ap.mission_start() == (ACCEPTED, "")
    assert ap.mode == Mode.AUTO
    assert f.run(seconds, until=lambda: not ap.armed), "mission did not end with a disarm"


def min_dist(points: np.ndarray, target) -> float:
    return float(np.min(np.linalg.norm(points - np.asarray(target), axis=1)))


# ----- commands and arming checks -----

def test_mode_and_arming_checks():
    from services.uav_agent.autopilot import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Mode

    f = Flight()
    ap = f.ap
    assert ap.set_mode(2)[0] == UNSUPPORTED  # ALT_HOLD is not implemented
    assert ap.mode == Mode.STABILIZE
    # No sensor sample yet, then less than 1 s of them.
    assert ap.arm() == (FAILED, "PreArm: waiting for position estimate")
    f.run(0.5)
    res, reason = ap.arm()
    assert (res, reason) == (FAILED, "PreArm: waiting for position estimate") and not ap.armed
    f.run(0.7)
    # AUTO is not an arming mode (a mission is needed to enter it at all).
    assert ap.set_mode(Mode.AUTO)[0] == DENIED
    items, _ = square_mission(f)
    assert ap.set_mission(items) == (ACCEPTED, "")
    assert ap.set_mode(Mode.AUTO) == (ACCEPTED, "")
    res, reason = ap.arm()
    assert res == FAILED and reason == "PreArm: Mode not armable" and not ap.armed
    # Battery check against BATT_LOW.
    assert ap.set_mode(Mode.GUIDED) == (ACCEPTED, "")
    ap.params["BATT_LOW"] = 100.0
    res, reason = ap.arm()
    assert res == FAILED and reason.startswith("PreArm: Battery")
    ap.params["BATT_LOW"] = 20.0
    # Take-off needs GUIDED and armed.
    assert ap.takeoff(10.0)[0] == FAILED
    assert ap.arm() == (ACCEPTED, "") and ap.armed and ap.landed
    assert ap.set_mode(Mode.LOITER) == (ACCEPTED, "")
    res, reason = ap.takeoff(10.0)
    assert res == FAILED and "GUIDED" in reason
    assert ap.set_mode(Mode.GUIDED) == (ACCEPTED, "")
    assert ap.takeoff(-1.0)[0] == DENIED
    # Force-arm skips the checks.
    assert ap.disarm() == (ACCEPTED, "") and not ap.armed
    assert ap.set_mode(Mode.AUTO) == (ACCEPTED, "")
    assert ap.arm(force=True) == (ACCEPTED, "")
    assert ap.disarm(force=True) == (ACCEPTED, "")
    # Home is where the vehicle armed, in ENU and geodetic terms.
    lat, lon, alt = ap.home_geodetic
    assert abs(lat - f.sc.home.lat_deg) < 1e-6 and abs(lon - f.sc.home.lon_deg) < 1e-6
    assert abs(alt - (f.sc.home.alt_m + ap.home_enu[2])) < 1e-6
    assert ap.set_speed(0.0)[0] == DENIED
    assert ap.set_speed(3.0) == (ACCEPTED, "") and ap.target_speed_m_s == 3.0
    assert ap.set_gimbal_pitch(0.5) == (ACCEPTED, "")
    assert f.ap.step(f_sensors(f))[1] == 0.5


def f_sensors(f: Flight) -> Sensors:
    from services.uav_agent.agent import sensors_from_state

    return sensors_from_state(f.phys.uav_state(1, f.tick, f.tick * f.sc.period_ns))


def test_disarmed_motors_are_off_and_auto_disarm_follows_param():
    from services.uav_agent.autopilot import ACCEPTED, Mode

    f = Flight()
    f.run(1.2)
    ap = f.ap
    assert ap.motors == (0.0, 0.0, 0.0, 0.0)
    ap.params["DISARM_DELAY"] = 3.0
    ap.set_mode(Mode.GUIDED)
    assert ap.arm() == (ACCEPTED, "")
    t_arm = f.t
    assert f.run(10.0, until=lambda: not ap.armed)
    assert 2.9 <= f.t - t_arm <= 3.2
    assert ap.motors == (0.0, 0.0, 0.0, 0.0)
    assert f.positions()[-1][2] < 0.2  # never left the ground


# ----- flight -----

def test_takeoff_and_hover_accuracy():
    f = Flight()
    f.take_off(10.0, settle_s=12.0)
    ap = f.ap
    assert ap.flying and not ap.landed
    home = ap.home_enu
    target = home + np.array([0.0, 0.0, 10.0])
    p = f.positions()[-1]
    assert abs(p[2] - target[2]) < 0.3
    t0 = f.t
    f.run(10.0)
    err = f.positions(since=t0) - target
    rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
    assert rms < 0.2, rms
    # Climb was vertical and limited to WPNAV_SPEED_UP (2.5 m/s, with a small overshoot allowance).
    v = f.velocities()
    assert v[:, 2].max() < 2.5 * 1.15
    assert np.max(np.linalg.norm(f.positions()[:, :2] - home[:2], axis=1)) < 0.3


def test_square_mission_holds_at_corners_then_lands_and_disarms():
    f = Flight()
    ap = f.ap
    items, corners = square_mission(f, side=40.0, alt=10.0, hold=5.0)
    fly_mission(f, items)
    P = f.positions()
    alt = ap.home_enu[2] + 10.0
    for x, y in corners:
        d = min_dist(P, (x, y, alt))
        assert d < 0.5, ((x, y), d)
    assert np.linalg.norm(P[-1][:2] - ap.home_enu[:2]) < 0.5
    assert ap.landed and not ap.armed
    assert f.seqs("mission_item_reached") == [1, 2, 3, 4, 5, 6]
    assert f.seqs("mission_current") == [1, 2, 3, 4, 5, 6]
    # Each corner was held for its 5 s: the vehicle stayed within 1 m of it for at least 5 s.
    T = np.array([t for t, _, _ in f.log[0]])
    for x, y in corners[:3]:
        near = T[np.linalg.norm(P - (x, y, alt), axis=1) < 1.0]
        assert near.max() - near.min() >= 5.0
    # Straight legs: the first leg (0,0)->(40,0) stays within 0.5 m of the line.
    leg = P[(P[:, 0] > 5) & (P[:, 0] < 35) & (P[:, 1] < 20)]
    assert np.abs(leg[:, 1]).max() < 0.5


def test_wpnav_speed_changes_flight_time():
    from services.uav_agent.autopilot import ACCEPTED

    def leg_time(speed_cm_s: float) -> float:
        f = Flight()
        f.take_off(5.0, settle_s=6.0)
        ap = f.ap
        ap.params["WPNAV_SPEED"] = speed_cm_s
        goal = ap.home_enu + np.array([30.0, 0.0, 5.0])
        t0 = f.t
        assert ap.set_target(position_enu=goal) == (ACCEPTED, "")
        assert f.run(40.0, until=lambda: np.linalg.norm(f.positions()[-1] - goal) < 0.3)
        return f.t - t0

    slow, fast = leg_time(200.0), leg_time(400.0)
    assert slow > fast + 5.0, (slow, fast)
    assert 15.0 < slow < 20.0  # 30 m at 2 m/s plus acceleration and settling


def test_rtl_returns_home_lands_and_disarms():
    from services.uav_agent.autopilot import ACCEPTED, Mode

    f = Flight()
    f.take_off(8.0, settle_s=6.0)
    ap = f.ap
    home = ap.home_enu.copy()
    assert ap.reposition(home + np.array([25.0, -15.0, 8.0])) == (ACCEPTED, "")
    f.run(14.0)
    assert np.linalg.norm(f.positions()[-1][:2] - (home[:2] + (25.0, -15.0))) < 0.5
    t0 = f.t
    assert ap.rtl() == (ACCEPTED, "") and ap.mode == Mode.RTL
    assert f.run(90.0, until=lambda: not ap.armed)
    P = f.positions(since=t0)
    assert P[:, 2].max() > home[2] + 14.5  # climbed to RTL_ALT (15 m) first
    assert np.linalg.norm(P[-1][:2] - home[:2]) < 0.5
    assert P[-1][2] < 0.2 and ap.landed


def test_homeward_while_a_mission_flies_its_rtl_item_and_in_rtl():
    """``homeward`` (what the cooperative layer reads to not offer help): the last item of a sweep
    (NAV_RETURN_TO_LAUNCH) counts as on the way home, the waypoints before it do not."""
    from services.uav_agent.autopilot import ACCEPTED, MissionItem, Mode

    f = Flight()
    ap = f.ap
    items, _ = square_mission(f, side=10.0, alt=6.0, hold=0.0)
    items[-1] = MissionItem(len(items) - 1, REL_ALT_INT, NAV_RTL)
    ap.set_mission(items)
    f.run(1.2)
    ap.set_mode(Mode.GUIDED)
    ap.arm()
    assert not ap.homeward
    assert ap.set_mode(Mode.AUTO) == (ACCEPTED, "")
    seen = []
    assert f.run(120.0, until=lambda: seen.append((ap.mission_current, ap.homeward)) or not ap.armed)
    before = {h for seq, h in seen if seq < len(items) - 1}
    at_rtl = [h for seq, h in seen[:-1] if seq == len(items) - 1]
    assert before == {False} and at_rtl and all(at_rtl), (before, len(at_rtl))
    assert not ap.homeward  # landed, disarmed
    f.take_off(6.0, settle_s=2.0)
    assert ap.mode == Mode.GUIDED and not ap.homeward
    ap.rtl()
    assert ap.homeward


def test_land_descends_at_land_speed_and_disarms():
    from services.uav_agent.autopilot import ACCEPTED, Mode

    f = Flight()
    f.take_off(6.0, settle_s=8.0)
    ap = f.ap
    xy = f.positions()[-1][:2]
    t0 = f.t
    assert ap.land() == (ACCEPTED, "") and ap.mode == Mode.LAND
    assert f.run(30.0, until=lambda: not ap.armed)
    V = f.velocities(since=t0 + 3.0)
    P = f.positions(since=t0 + 3.0)
    descending = V[P[:, 2] > 1.0]
    assert abs(np.median(descending[:, 2]) + 0.5) < 0.05  # LAND_SPEED 50 cm/s
    assert np.linalg.norm(f.positions()[-1][:2] - xy) < 0.3
    assert "Land complete" in f.texts()


def test_fence_breach_triggers_rtl_once():
    from services.uav_agent.autopilot import ACCEPTED, Mode

    f = Flight()
    ap = f.ap
    ap.params["FENCE_RADIUS"] = 15.0
    f.take_off(6.0, settle_s=7.0)
    assert not ap.fence_breached()
    assert ap.set_target(position_enu=ap.home_enu + np.array([40.0, 0.0, 6.0])) == (ACCEPTED, "")
    assert f.run(20.0, until=lambda: ap.mode == Mode.RTL)
    breach = [t for t in f.texts() if t.startswith("Fence Breach")]
    assert len(breach) == 1
    x_at_switch = f.positions()[-1][0] - ap.home_enu[0]
    assert 14.5 < x_at_switch < 16.0
    assert f.run(90.0, until=lambda: not ap.armed)
    assert len([t for t in f.texts() if t.startswith("Fence Breach")]) == 1
    assert np.linalg.norm(f.positions()[-1][:2] - ap.home_enu[:2]) < 0.5


def test_mission_frames_do_items_and_pass_through_waypoint():
    from services.uav_agent.autopilot import ACCEPTED, MissionItem, Mode

    f = Flight()
    ap = f.ap
    h = f.sc.home
    lat, lon = f.latlon(-10.0, 20.0)
    items = [
        f.home_item(),
        MissionItem(1, REL_ALT_INT, NAV_TAKEOFF, z=6.0),
        MissionItem(2, MISSION, DO_MOUNT_CONTROL, param1=-45.0, z=2),
        MissionItem(3, LOCAL_NED, NAV_WAYPOINT, x=10.0, y=5.0, z=-6.12),  # 10 m north, 5 m east; pass-through
        MissionItem(4, LOCAL_ENU, NAV_WAYPOINT, x=5.0, y=20.0, z=6.12, param1=1.0),
        MissionItem(5, MISSION, DO_CHANGE_SPEED, param1=1, param2=2.0),
        MissionItem(6, GLOBAL_INT, NAV_LOITER_TIME, param1=2.0, x=lat, y=lon, z=h.alt_m + 8.12),
        MissionItem(7, REL_ALT_INT, NAV_LAND, x=f.latlon(-10.0, 10.0)[0], y=f.latlon(-10.0, 10.0)[1]),
    ]
    assert ap.set_mission(items) == (ACCEPTED, "")
    f.run(1.2)
    ap.set_mode(Mode.GUIDED)
    ap.arm()
    assert ap.set_mode(Mode.AUTO) == (ACCEPTED, "")  # landed: allowed because item 1 is a take-off
    assert f.run(120.0, until=lambda: not ap.armed)
    P = f.positions()
    V = f.velocities()
    assert min_dist(P, (5.0, 10.0, 6.12)) < 2.0  # pass-through: within WPNAV_RADIUS
    i = int(np.argmin(np.linalg.norm(P - (5.0, 10.0, 6.12), axis=1)))
    assert np.linalg.norm(V[i][:2]) > 1.0  # ... without stopping there
    assert min_dist(P, (5.0, 20.0, 6.12)) < 0.3
    assert min_dist(P, (-10.0, 20.0, 8.12)) < 0.3
    assert np.linalg.norm(P[-1][:2] - (-10.0, 10.0)) < 0.5
    assert abs(ap.gimbal_pitch_cmd_rad - math.radians(45.0)) < 1e-9
    # The leg after DO_CHANGE_SPEED is flown at 2 m/s.
    T = np.array([t for t, _, _ in f.log[0]])
    reached = {e.seq: t for t, e in f.events[0] if e.kind == "mission_item_reached"}
    leg = (T > reached[4] + 2.0) & (T < reached[4] + 5.0)
    assert abs(np.linalg.norm(V[leg][:, :2], axis=1).mean() - 2.0) < 0.2
    assert f.seqs("mission_item_reached") == [1, 3, 4, 6, 7]


def test_set_mission_current_jumps_and_mission_end_holds():
    from services.uav_agent.autopilot import ACCEPTED, DENIED, Mode

    f = Flight()
    ap = f.ap
    items, corners = square_mission(f, side=20.0, alt=5.0, hold=0.0)
    items = items[:-1]  # no LAND: the mission ends holding at the last corner
    ap.set_mission(items)
    f.take_off(5.0, settle_s=5.0)
    assert ap.set_mission_current(4) == (ACCEPTED, "")
    assert ap.mission_current == 4
    assert ap.set_mission_current(99)[0] == DENIED
    assert ap.set_mode(Mode.AUTO) == (ACCEPTED, "")
    assert ap.mission_current == 4
    f.run(40.0)
    P = f.positions()
    assert min_dist(P, (0.0, 20.0, ap.home_enu[2] + 5.0)) < 0.5
    assert min_dist(P[:, :2], (20.0, 0.0)) > 5.0  # items 2 and 3 were skipped
    assert f.seqs("mission_current")[-2:] == [4, 5]
    assert ap.armed and ap.flying and ap.mode == Mode.AUTO
    assert np.linalg.norm(P[-1] - (0.0, 0.0, ap.home_enu[2] + 5.0)) < 0.3
    assert "Mission complete" in f.texts()


def test_guided_velocity_target_and_timeout():
    from services.uav_agent.autopilot import ACCEPTED

    f = Flight()
    f.take_off(5.0, settle_s=6.0)
    ap = f.ap
    t0 = f.t
    for _ in range(200):  # 4 s of 2 m/s east, refreshed every tick
        assert ap.set_target(velocity_enu=np.array([2.0, 0.0, 0.0])) == (ACCEPTED, "")
        f.run(0.02)
    v = f.velocities(since=t0 + 2.0)
    assert abs(v[:, 0].mean() - 2.0) < 0.1 and np.abs(v[:, 1]).max() < 0.2
    f.run(6.0)  # no refresh: ArduCopter stops after 3 s
    assert np.linalg.norm(f.velocities()[-1]) < 0.1


def test_determinism_and_multi_uav():
    from services.uav_agent.autopilot import ACCEPTED, Mode

    def run() -> np.ndarray:
        f = Flight(count=3, seed=7)
        f.run(1.2)
        for ap in f.aps:
            ap.set_mode(Mode.GUIDED)
            ap.arm()
            ap.takeoff(4.0 + ap.cfg.uav_id)
        f.run(6.0)
        for ap in f.aps:
            assert ap.set_target(position_enu=ap.home_enu + np.array([10.0, 5.0, 3.0 + ap.cfg.uav_id]))[0] == ACCEPTED
        f.run(6.0)
        return np.concatenate([f.positions(i) for i in (1, 2, 3)])

    a, b = run(), run()
    assert np.array_equal(a, b)
    n = len(a) // 3
    assert abs((a[2 * n - 1, 2] - a[n - 1, 2]) - 1.0) < 0.1  # each vehicle flew its own target


def test_step_cost():
    f = Flight()
    f.take_off(5.0, settle_s=5.0)
    per_step_us = f.step_s / f.steps * 1e6
    # The budget is well under 100 us on a desktop CPU; the bound here only catches gross regressions.
    assert per_step_us < 1000.0, per_step_us


@pytest.mark.parametrize("gust", [0.0, 1.0])
def test_hover_in_gusts(gust):
    f = Flight(wind={"gust_std_m_s": gust, "mean_m_s": (2.0, 0.0, 0.0)})
    f.take_off(10.0, settle_s=12.0)
    t0 = f.t
    f.run(8.0)
    err = f.positions(since=t0) - (f.ap.home_enu + (0.0, 0.0, 10.0))
    assert float(np.sqrt(np.mean(np.sum(err * err, axis=1)))) < 0.2


def test_yaw_target_and_heading_hold():
    from services.uav_agent.autopilot import ACCEPTED

    from shared.geometry import euler_enu_flu
    f = Flight()
    f.take_off(5.0, settle_s=6.0)
    ap = f.ap
    yaw0 = euler_enu_flu(f.phys.data.qpos[3:7])[2]
    assert abs(yaw0) < 0.05  # held through the take-off
    assert ap.set_target(position_enu=ap.home_enu + (5.0, 0.0, 5.0), yaw_enu_rad=1.2) == (ACCEPTED, "")
    f.run(6.0)
    assert abs(euler_enu_flu(f.phys.data.qpos[3:7])[2] - 1.2) < 0.02
    assert np.linalg.norm(f.positions()[-1] - (ap.home_enu + (5.0, 0.0, 5.0))) < 0.2


def test_leaning_vehicle_may_not_arm():
    from services.uav_agent.autopilot import FAILED, Mode, Sensors

    f = Flight()
    ap = f.ap
    s = f_sensors(f)
    tilt = math.radians(40.0)
    q = np.array([math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0])
    for k in range(60):
        ap.step(Sensors(**{**s.__dict__, "sim_time_ns": k * f.sc.period_ns, "quaternion_wxyz": q}))
    ap.set_mode(Mode.GUIDED)
    assert ap.arm() == (FAILED, "PreArm: Leaning")


def test_low_battery_rtl_then_critical_land_and_remaining_time():
    # A 2 Wh pack: about 48 s of hover at ~150 W, so both failsafes come within a minute.
    from services.uav_agent.autopilot import ACCEPTED, Mode

    f = Flight(uavs={"count": 1, "airframe": {"battery_capacity_wh": 2.0}})
    ap = f.ap
    ap.params["BATT_CAPACITY"] = 2.0
    f.take_off(8.0, settle_s=6.0)
    left = ap.battery_time_remaining_s
    soc = ap.sensors.battery_remaining
    # Hover power ~150 W: the estimate is what is left of 2 Wh at that draw.
    assert left == pytest.approx(soc * 2.0 * 3600.0 / 150.0, rel=0.2)
    assert ap.battery_range_m == pytest.approx(left * ap.params["WPNAV_SPEED"] / 100.0)
    assert ap.reposition(ap.home_enu + np.array([30.0, 0.0, 8.0])) == (ACCEPTED, "")
    assert f.run(60.0, until=lambda: ap.mode == Mode.RTL)
    assert ap.sensors.battery_remaining <= 0.20 + 1e-3
    assert [t for t in f.texts() if t.startswith("Battery low")], f.texts()
    assert f.run(60.0, until=lambda: ap.mode == Mode.LAND)
    assert ap.sensors.battery_remaining <= 0.10 + 1e-3
    assert [t for t in f.texts() if t.startswith("Battery critical")]
    assert f.run(60.0, until=lambda: not ap.armed)
    assert ap.landed


# ----- the sync period against the rate loop's stability -----
def test_rate_loop_margins_at_the_default_period_match_the_design_and_shrink_with_longer_periods():
    from services.uav_agent.control import rate_loop_margins, rate_loop_worst_margins

    nominal = rate_loop_margins(0.02)
    # control.py's design figures at T = 20 ms, tau = 25 ms: 51 deg, 20 dB, damping 0.88.
    assert abs(nominal["phase_margin_deg"] - 51.0) < 1.5, nominal
    assert abs(nominal["gain_margin_db"] - 20.4) < 0.5, nominal
    assert 0.85 < nominal["min_damping"] < 0.92 and nominal["max_pole_radius"] < 0.8, nominal
    pm = [rate_loop_margins(t)["phase_margin_deg"] for t in (0.02, 0.03, 0.04, 0.06, 0.1)]
    gm = [rate_loop_margins(t)["gain_margin_db"] for t in (0.02, 0.03, 0.04, 0.06, 0.1)]
    assert pm == sorted(pm, reverse=True) and gm == sorted(gm, reverse=True), (pm, gm)
    # 40 ms still has textbook margins (> 30 deg, > 6 dB) even with the slower motor or +-30 % rotor effectiveness;
    # 100 ms does not.
    worst40 = rate_loop_worst_margins(0.04)
    assert worst40["phase_margin_deg"] > 30 and worst40["gain_margin_db"] > 6 and worst40["max_pole_radius"] < 1.0
    assert worst40["phase_margin_deg"] < rate_loop_margins(0.04)["phase_margin_deg"]  # the worst case is worse
    slow = rate_loop_margins(0.1)
    assert slow["gain_margin_db"] < 6 and slow["min_damping"] < 0.3, slow
    # The gain margin means what it says: 10 % below it the loop is stable, 10 % above it is not.
    gain40 = 10 ** (rate_loop_margins(0.04)["gain_margin_db"] / 20)
    assert rate_loop_margins(0.04, effectiveness=0.9 * gain40)["max_pole_radius"] < 1.0
    assert rate_loop_margins(0.04, effectiveness=1.1 * gain40)["max_pole_radius"] > 1.0


@pytest.mark.parametrize("period_ms", [40])
def test_a_longer_sync_period_still_flies_the_square_and_holds_hover_in_gusts(period_ms):
    f = Flight(timing={"sync_period_ms": period_ms}, wind={"gust_std_m_s": 1.0, "mean_m_s": (2.0, 0.0, 0.0)})
    assert f.sc.period_ns == period_ms * 1_000_000
    f.take_off(10.0, settle_s=12.0)
    t0 = f.t
    f.run(8.0)
    err = f.positions(since=t0) - (f.ap.home_enu + (0.0, 0.0, 10.0))
    assert float(np.sqrt(np.mean(np.sum(err * err, axis=1)))) < 0.2
    g = Flight(timing={"sync_period_ms": period_ms})
    items, corners = square_mission(g, side=40.0, alt=10.0, hold=2.0)
    ap = g.ap
    fly_mission(g, items)
    P = g.positions()
    for x, y in corners:
        assert min_dist(P, (x, y, ap.home_enu[2] + 10.0)) < 0.5, (x, y)
    assert np.linalg.norm(P[-1][:2] - ap.home_enu[:2]) < 0.5
