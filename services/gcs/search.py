"""The search mission of a scenario: region, sub-areas, plans and the MAVLink mission of each UAV.

:func:`plan_search` is a pure function of the scenario, so every service that
needs the plan (the GCS that flies it, the world that scores it) computes the
same one. :func:`mission_items` turns one UAV's plan into the mission the GCS
uploads (after the fence of :func:`fence_items`, when the scenario has
keep-outs): item 0 home, NAV_TAKEOFF to the search altitude, DO_CHANGE_SPEED,
DO_MOUNT_CONTROL (gimbal pitch), one NAV_WAYPOINT per plan point, then
NAV_RETURN_TO_LAUNCH. The first and last plan points are where the sweep
starts and ends (:attr:`UavMission.sweep_first_seq` / ``sweep_last_seq``).
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass

from shapely.geometry import Polygon

from shared import geometry
from shared.camera import Camera, FootprintExtent, footprint_extent
from shared.mission import MissionItem
from shared.pod import PodCurve
from shared.nofly import REGION_CLEARANCE_M, NoFly, scenario_nofly  # noqa: F401 (REGION_CLEARANCE_M: re-exported)
from shared.scenario import MissionKind, PlannerKind, Scenario, ScenarioError
from services.gcs.decomposition import UavTask, plan_mission
from services.gcs.planning import CoveragePlanner, PaperPlanner, Planner, PlanningError

# MAVLink values (pymavlink's names; kept numeric so this module stays free of pymavlink).
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_MOUNT_CONTROL = 205
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_MISSION_TYPE_FENCE = 1
INCLUSION_FENCE_MARGIN_M = 5.0  # the inclusion fence is the region grown by this: room for overshoot in turns
FIRST_WAYPOINT_SEQ = 4  # home, takeoff, speed, mount, then the plan's points


@dataclass(frozen=True)
class SearchPlan:
    """Everything the search needs: ``tasks[i]`` belongs to UAV i + 1."""

    region: Polygon
    camera: Camera
    gimbal_pitch_rad: float
    altitude_m: float
    speed_m_s: float
    planner: str
    tasks: tuple[UavTask, ...]
    margin_m: float = 0.0  # how far outside the region flight may go: search.turn_margin_m, 0 with stay_inside
    nofly: NoFly | None = None  # what the plans avoid (make_nofly)


@dataclass(frozen=True)
class UavMission:
    """One UAV's mission items and, in ``fence``, the fence the GCS uploads before them (empty:
    none)."""

    uav_id: int
    items: tuple[MissionItem, ...]
    sweep_first_seq: int
    sweep_last_seq: int
    fence: tuple[MissionItem, ...] = ()


def region_polygon(sc: Scenario) -> Polygon:
    """The region of interest with its keep-out zones as holes, world ENU [m]."""
    return Polygon(sc.search.region_m, holes=[list(z) for z in sc.search.keep_out_m])


def keep_out_polygons(sc: Scenario) -> list[Polygon]:
    """The scenario's keep-out zones, world ENU [m]."""
    return [Polygon(z) for z in sc.search.keep_out_m]


def make_nofly(sc: Scenario) -> NoFly:
    """What planned flight avoids (:func:`shared.nofly.scenario_nofly`)."""
    return scenario_nofly(sc)


def make_planner(sc: Scenario) -> Planner:
    s = sc.search
    nofly = make_nofly(sc)
    if s.planner == PlannerKind.PAPER:
        return PaperPlanner(nofly=nofly)
    band = None
    if s.plan_band_m is not None:
        near, far, width = s.plan_band_m
        band = FootprintExtent(near_m=near, far_m=far, near_width_m=width, far_width_m=width)
    if s.lane_pod is not None:
        # Lanes 2 * reach apart: the planner spaces them at swath * (1 - overlap).
        reach = PodCurve.from_pairs(s.pod_curve).reach_m(s.lane_pod)
        ext = band or footprint_extent(sc.camera.model(), sc.mission.altitude_m, math.radians(sc.camera.gimbal_pitch_deg))
        width = 2.0 * reach / (1.0 - s.overlap)
        band = FootprintExtent(near_m=ext.near_m, far_m=ext.far_m, near_width_m=width, far_width_m=width)
    return CoveragePlanner(overlap=s.overlap, lateral_accel_m_s2=s.lateral_accel_m_s2, margin_m=s.turn_margin_m,
                           band=band, nofly=nofly)


def plan_search(sc: Scenario) -> SearchPlan:
    """Decompose the region, assign sub-areas to UAVs by their start positions and plan each path.

    Raises :class:`ScenarioError` naming the cause when the scenario cannot be planned (region
    smaller than one footprint, more UAVs than the region can use, a planner refusing a sub-area).
    """
    if sc.mission.kind != MissionKind.SEARCH:
        raise ScenarioError(f"mission.kind is {sc.mission.kind.value!r}, not 'search': nothing to plan")
    camera = sc.camera.model()
    pitch = math.radians(sc.camera.gimbal_pitch_deg)
    try:
        tasks = plan_mission(region_polygon(sc), sc.start_positions(), camera, sc.mission.altitude_m,
                             sc.mission.speed_m_s, make_planner(sc), pitch)
    except PlanningError as exc:
        raise ScenarioError(f"search cannot be planned ({sc.uavs.count} UAVs, search.planner="
                            f"{sc.search.planner.value}, mission.altitude_m={sc.mission.altitude_m}): {exc}") from None
    return SearchPlan(region=region_polygon(sc), camera=camera, gimbal_pitch_rad=pitch,
                      altitude_m=sc.mission.altitude_m, speed_m_s=sc.mission.speed_m_s,
                      planner=sc.search.planner.value, tasks=tuple(tasks),
                      margin_m=0.0 if sc.search.stay_inside else sc.search.turn_margin_m, nofly=make_nofly(sc))


def fence_items(sc: Scenario) -> tuple[MissionItem, ...]:
    """The scenario's fence as ArduPilot fence items (MAV_MISSION_TYPE_FENCE, as MAVProxy's ``fence
    load`` uploads them): one exclusion polygon per keep-out and, with ``search.stay_inside``, the
    region grown by ``INCLUSION_FENCE_MARGIN_M`` as an inclusion polygon (the plans keep
    ``REGION_CLEARANCE_M`` inside the region itself; the margin leaves room for a vehicle's
    overshoot in a turn before the breach sends it home); param1 is each polygon's vertex count,
    frame MAV_FRAME_GLOBAL."""
    polys = [(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, z) for z in sc.search.keep_out_m]
    if sc.search.stay_inside:
        grown = Polygon(sc.search.region_m).buffer(INCLUSION_FENCE_MARGIN_M, join_style="mitre", mitre_limit=2.0)
        polys.append((MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, list(grown.exterior.coords)[:-1]))
    items: list[MissionItem] = []
    for cmd, verts in polys:
        for x, y in verts:
            lat, lon = _global(sc, x, y)
            items.append(MissionItem(seq=len(items), frame=MAV_FRAME_GLOBAL, command=cmd, param1=float(len(verts)),
                                     x=lat, y=lon, z=0.0, mission_type=MAV_MISSION_TYPE_FENCE))
    return tuple(items)


def _global(sc: Scenario, x: float, y: float) -> tuple[int, int]:
    lat, lon, _ = geometry.enu_to_geodetic(x, y, 0.0, sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def mission_items(sc: Scenario, plan: SearchPlan, uav_id: int) -> UavMission:
    """The MAVLink mission of UAV ``uav_id`` (1-based) for ``plan``; item 0 is its start position."""
    task = plan.tasks[uav_id - 1]
    sx, sy = sc.start_positions()[uav_id - 1]
    hx, hy = _global(sc, sx, sy)
    alt = plan.altitude_m
    items = [
        MissionItem(seq=0, frame=MAV_FRAME_GLOBAL, command=MAV_CMD_NAV_WAYPOINT, x=hx, y=hy, z=sc.home.alt_m),
        MissionItem(seq=1, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, command=MAV_CMD_NAV_TAKEOFF, x=0, y=0, z=alt),
        MissionItem(seq=2, frame=MAV_FRAME_MISSION, command=MAV_CMD_DO_CHANGE_SPEED, param1=1.0,
                    param2=plan.speed_m_s, param3=-1.0),
        # param1 pitch [deg]: -90 straight down (MAV_MOUNT_MODE_MAVLINK_TARGETING)
        MissionItem(seq=3, frame=MAV_FRAME_MISSION, command=MAV_CMD_DO_MOUNT_CONTROL,
                    param1=math.degrees(plan.gimbal_pitch_rad) - 90.0),
    ]
    assert len(items) == FIRST_WAYPOINT_SEQ
    for x, y in task.plan.waypoints:
        lat, lon = _global(sc, x, y)
        items.append(MissionItem(seq=len(items), frame=MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 command=MAV_CMD_NAV_WAYPOINT, x=lat, y=lon, z=alt))
    last = len(items) - 1
    items.append(MissionItem(seq=len(items), frame=MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             command=MAV_CMD_NAV_RETURN_TO_LAUNCH, x=0, y=0, z=0.0))
    return UavMission(uav_id=uav_id, items=tuple(items), sweep_first_seq=FIRST_WAYPOINT_SEQ, sweep_last_seq=last,
                      fence=fence_items(sc))


def remainder_mission(sc: Scenario, old: UavMission, from_seq: int, uav_id: int) -> UavMission:
    """UAV ``uav_id``'s mission for the part of ``old``'s sweep not flown: its own start position as
    item 0, the same take-off, speed and camera items, ``old``'s waypoints from item ``from_seq``
    to the end of its sweep, then RTL (re-planning an abandoned sub-area)."""
    if not old.sweep_first_seq <= from_seq <= old.sweep_last_seq:
        raise ValueError(f"from_seq={from_seq} is outside the sweep items {old.sweep_first_seq}..{old.sweep_last_seq}")
    sx, sy = sc.start_positions()[uav_id - 1]
    hx, hy = _global(sc, sx, sy)
    items = [dataclasses.replace(old.items[0], x=hx, y=hy)]
    items += [dataclasses.replace(it, seq=len(items) + k) for k, it in enumerate(old.items[1:FIRST_WAYPOINT_SEQ])]
    for it in old.items[from_seq:old.sweep_last_seq + 1]:
        items.append(dataclasses.replace(it, seq=len(items)))
    last = len(items) - 1
    items.append(dataclasses.replace(old.items[-1], seq=len(items)))
    return UavMission(uav_id=uav_id, items=tuple(items), sweep_first_seq=FIRST_WAYPOINT_SEQ, sweep_last_seq=last,
                      fence=old.fence)
