"""The scenario: one YAML file -> one validated, frozen model.

Every section forbids unknown keys, so a typo is an error naming the key.
``mtst schema`` prints the JSON schema of :class:`Scenario`.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shared.pod import PodCurve


# Limits every scenario file is held to (a file beyond them gets an error naming the cause):
MAX_FILE_BYTES = 1 << 20  # 1 MiB of YAML
MAX_DEPTH = 32  # nesting of mappings and lists
MAX_ABS_NUMBER = 1.0e9  # any number in the file [its field's unit]; coordinates are far smaller
MAX_REGION_KM2 = 1000.0  # search region area: larger plans are refused [km^2]
MAX_POLYGON_VERTICES = 10000


def _bool_for_number(cls: type[BaseModel], data: object) -> object:
    """A YAML boolean (``yes``, ``on``, ``true``) where a number belongs is an error, not 1."""
    if isinstance(data, dict):
        for name, f in cls.model_fields.items():
            v = data.get(name)
            if isinstance(v, bool) and f.annotation in (int, float, int | None, float | None):
                raise ValueError(f"{name}: {v!r} is a boolean (YAML reads yes/no/on/off as booleans), "
                                 "not a number")
    return data


# UAV i's mission link (mission layer <-> autopilot) is on uavs.mavlink_base_port + this + i.
MISSION_LINK_PORT_OFFSET = 1000

class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, str_max_length=4096)

    @model_validator(mode="before")
    @classmethod
    def _strict_numbers(cls, data: object) -> object:
        return _bool_for_number(cls, data)


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the field or the cause."""


class Home(_Section):
    lat_deg: float = Field(47.397742, ge=-90, le=90, description="Geodetic latitude of the world origin [deg]")
    lon_deg: float = Field(8.545594, ge=-180, le=180, description="Geodetic longitude of the world origin [deg]")
    alt_m: float = Field(488.0, description="Altitude of the world origin above mean sea level [m]")


class Layout(_Section):
    kind: Literal["grid", "line"] = Field("grid", description="How start positions are laid out")
    spacing_m: float = Field(5.0, gt=0, description="Distance between neighbouring start positions [m]")
    origin_m: tuple[float, float] = Field((0.0, 0.0), description="First start position, world ENU x, y [m]")


class Airframe(_Section):
    """Iris-class quadrotor (values after the PX4/ArduPilot Iris models)."""

    mass_kg: float = Field(1.5, gt=0.1, le=25, description="Take-off mass [kg]")
    arm_length_m: float = Field(0.25, gt=0.05, le=2, description="Centre to rotor axis [m]")
    inertia_kg_m2: tuple[float, float, float] = Field(
        (0.029125, 0.029125, 0.055225), description="Principal inertia about body x, y, z [kg m^2]"
    )
    max_thrust_per_rotor_n: float = Field(7.07, gt=0, description="Thrust of one rotor at full command [N]")
    torque_per_thrust_m: float = Field(0.06, gt=0, description="Rotor drag torque / thrust ratio [N m / N]")
    motor_time_constant_s: float = Field(0.025, gt=0, le=0.5, description="First-order motor lag [s]")
    drag_coefficient: float = Field(
        0.05, ge=0,
        description="Body drag force per squared airspeed [N s^2/m^2] (0.05: about 11 degrees of lean at 8 m/s)",
    )
    battery_capacity_wh: float = Field(36.6, gt=0, description="Usable battery energy when full (3S 3300 mAh) [Wh]")
    battery_cells: int = Field(3, ge=1, le=14, description="Series cells of the LiPo battery [count]")


class Uavs(_Section):
    count: int = Field(9, ge=1, le=200, description="Number of UAVs [count]")
    layout: Layout = Field(default_factory=Layout)
    airframe: Airframe = Field(default_factory=Airframe)
    battery_initial: tuple[float, ...] = Field(
        (), description="Initial state of charge of UAV 1, 2, ... [fraction 0-1]; missing ones start full")
    battery_swap_s: float | None = Field(
        None, gt=0, le=3600,
        description="Ground crew: a UAV standing disarmed within 3 m of its launch point this long after a "
        "flight gets a full battery [s] (counted in metrics.json battery_swaps); null: no swaps",
    )
    mavlink_base_port: int = Field(
        14560, ge=1024, le=65000,
        description="UAV i listens for MAVLink (UDP) on base + i; the mission layer uses base + 1000 + i",
    )
    autopilot: Literal["builtin", "ardupilot"] | tuple[Literal["builtin", "ardupilot"], ...] = Field(
        "builtin",
        description="Each UAV's autopilot: 'builtin' (the project's own) or 'ardupilot' (ArduCopter SITL, "
        "flying the world's quadrotor over SITL's JSON interface); one value for every UAV, or a list for "
        "UAV 1, 2, ... (missing ones builtin)",
    )
    ardupilot_binary: str | None = Field(
        None, max_length=1024,
        description="ArduCopter SITL binary for 'ardupilot' UAVs; null: the ARDUPILOT_SITL environment "
        "variable, else ../shared/ardupilot/arducopter next to the checkout",
    )

    def autopilot_of(self, uav_id: int) -> str:
        """'builtin' or 'ardupilot' for UAV ``uav_id`` (1-based)."""
        if isinstance(self.autopilot, str):
            return self.autopilot
        return self.autopilot[uav_id - 1] if uav_id <= len(self.autopilot) else "builtin"


class Timing(_Section):
    """How simulated time is cut up. The defaults, and why:

    - ``physics_rate_hz=500`` (10 steps per tick): the fastest dynamics in the
      model are the 25 ms motor lag and the attitude modes (~15 rad/s);
      explicit Euler at 2 ms resolves both with margin and stays stable for
      ground contact. 1000 Hz doubles the physics cost per tick and changes the
      flown paths by millimetres.
    - ``sync_period_ms=20`` (50 Hz barrier; the autopilot runs once per tick):
      the lowest rate at which the rate loop, designed on the exact discrete
      model with the motor lag, keeps ~50 degrees of phase margin
      (services/uav_agent/control.py explains the design); a 10 ms tick would
      double the barrier's cost per simulated second (a fixed number of Zenoh
      deliveries per tick), which dominates the run time. Longer periods keep
      the loop stable with thinner margins (40 ms: 42 deg, 13.7 dB) and run
      faster, but not in proportion: the physics, the telemetry and the mission
      layer cost the same per simulated second (``benchmarks/bench_lockstep.py
      --periods``; the measured figures are in docs/results.md).
    - ``mission_rate_hz=10``: the companion-computer rate of DroneKit-style
      mission layers; each exchange costs MAVLink packing and parsing on both sides.
    """

    sync_period_ms: int = Field(
        20, ge=1, le=200,
        description="Length of one barrier tick (UAV phase + network phase) [ms]; the autopilot runs once per tick",
    )
    physics_rate_hz: int = Field(500, ge=500, le=10000, description="MuJoCo integration rate [Hz]")
    mission_rate_hz: float = Field(
        10.0, gt=0, le=1000,
        description="Rate of the mission layer's MAVLink exchange with its autopilot [Hz]",
    )
    duration_s: float = Field(600.0, gt=0, description="Simulated time limit of the run [s]")
    realtime_factor_max: float | None = Field(
        None, gt=0,
        description="Pace the run to at most this many simulated seconds per wall second (None = as fast as possible)",
    )
    start_epoch_s: int = Field(
        1_767_225_600, ge=0, le=4_102_444_800,
        description="Calendar time at simulated time 0, Unix seconds UTC (default 2026-01-01T00:00:00Z); "
        "SYSTEM_TIME.time_unix_usec is this plus the simulated time, never the wall clock",
    )

    @model_validator(mode="after")
    def _commensurate(self) -> "Timing":
        period_ns = self.sync_period_ms * 1_000_000
        step_ns = 1_000_000_000 // self.physics_rate_hz
        if 1_000_000_000 % self.physics_rate_hz or period_ns % step_ns:
            raise ValueError(
                f"sync_period_ms={self.sync_period_ms} is not a whole number of physics steps at "
                f"physics_rate_hz={self.physics_rate_hz}"
            )
        if self.mission_rate_hz > 1000 / self.sync_period_ms:
            raise ValueError(
                f"mission_rate_hz={self.mission_rate_hz} is faster than the tick rate "
                f"({1000 / self.sync_period_ms:g} Hz)"
            )
        return self


class LossPolicy(str, Enum):
    END = "end"
    DROP = "drop"


class Barrier(_Section):
    startup_timeout_s: float = Field(120.0, gt=0, description="Wall time to wait for all participants to register [s]")
    deadline_s: float = Field(10.0, gt=0, description="Wall time without a heartbeat after which the barrier loses "
                              "a participant it waits on (a stopped or hung process; a slow one is waited for) [s]")
    on_participant_loss: LossPolicy = Field(
        LossPolicy.END,
        description="'end': the run ends naming the participant; 'drop': it is removed and its UAV marked lost",
    )


class MissionKind(str, Enum):
    SQUARE = "square"
    IDLE = "idle"
    SEARCH = "search"


class Mission(_Section):
    kind: MissionKind = Field(
        MissionKind.SQUARE,
        description="'square' / 'idle': what each UAV's mission layer does; 'search': the GCS plans the "
        "search region and flies every UAV through MAVLink (the mission layers stay idle)",
    )
    altitude_m: float = Field(10.0, gt=0, le=500, description="Flight altitude above home [m]")
    speed_m_s: float = Field(5.0, gt=0, le=30, description="Horizontal cruise speed [m/s]")
    square_side_m: float = Field(40.0, gt=0, description="Side of the square flown by 'square' [m]")
    hover_s: float = Field(5.0, ge=0, le=600, description="Hold time after take-off and at each corner [s]")
    idle_uavs: tuple[int, ...] = Field(
        (), description="UAVs whose mission layer stays idle (left to external MAVLink tools)"
    )


class CameraSpec(_Section):
    """The onboard gimbal camera. Fields of view come from ``hfov_rad`` or, when all three are
    given, from the sensor size and focal length (paper eqs. (3), (4))."""

    hfov_rad: float = Field(2.0, gt=0, lt=3.14159, description="Horizontal field of view [rad]")
    sensor_width_mm: float | None = Field(None, gt=0, description="Sensor width [mm] (with height and focal length)")
    sensor_height_mm: float | None = Field(None, gt=0, description="Sensor height [mm]")
    focal_length_mm: float | None = Field(None, gt=0, description="Focal length [mm]")
    width_px: int = Field(640, ge=16, le=8192, description="Image width [px]")
    height_px: int = Field(480, ge=16, le=8192, description="Image height [px]")
    fps: float = Field(30.0, gt=0, le=240, description="Frame rate [frames/s]")
    gimbal_pitch_deg: float = Field(
        0.0, ge=-89.9, le=89.9,
        description="Gimbal pitch from nadir during the search [deg]; 0 looks straight down, positive tilts "
        "forward along the flight direction",
    )

    @model_validator(mode="after")
    def _sensor_all_or_none(self) -> "CameraSpec":
        given = [v is not None for v in (self.sensor_width_mm, self.sensor_height_mm, self.focal_length_mm)]
        if any(given) and not all(given):
            raise ValueError("camera: sensor_width_mm, sensor_height_mm and focal_length_mm go together")
        return self

    def model(self):
        """The :class:`shared.camera.Camera` this section describes."""
        from shared.camera import Camera

        if self.focal_length_mm is not None:
            return Camera.from_sensor(self.sensor_width_mm, self.sensor_height_mm, self.focal_length_mm,
                                      self.width_px, self.height_px, self.fps)
        return Camera(hfov_rad=self.hfov_rad, width_px=self.width_px, height_px=self.height_px, fps=self.fps)


class PlannerKind(str, Enum):
    COVERAGE = "coverage"
    PAPER = "paper"


class Search(_Section):
    """The search region and how the GCS covers it (``mission.kind: search``).

    Polygons are lists of world ENU (x, y) vertices [m] relative to ``home``; the region must be a
    simple polygon, keep-out zones lie inside it.
    """

    region_m: tuple[tuple[float, float], ...] = Field(
        ((0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)),
        description="Region of interest: simple polygon, world ENU (x, y) vertices [m]",
    )
    keep_out_m: tuple[tuple[tuple[float, float], ...], ...] = Field(
        (), description="Keep-out zones inside the region: polygons of world ENU (x, y) vertices [m]"
    )
    planner: PlannerKind = Field(
        PlannerKind.COVERAGE,
        description="'coverage': lanes from the true footprint with overlap, fewest turns; "
        "'paper': the paper's lawnmower, eqs. (5)-(10)",
    )
    overlap: float = Field(0.08, ge=0, lt=0.9, description="Side overlap of neighbouring lanes (coverage planner)")
    plan_band_m: tuple[float, float, float] | None = Field(
        None, description="Coverage planner: plan lanes for this band of ground instead of the camera footprint: "
        "(near, far, width) [m], near and far ahead of the UAV (e.g. where the detector finds the target)")
    detect_min_px: float | None = Field(
        30.0, gt=0, description="Coverage evaluator: also count coverage only where the target would be "
        "detectable: its image box (an upright cylinder of the first target's size) wholly in the image "
        "and its longer side at least this many pixels [px]; null: not evaluated")
    pod_curve: tuple[tuple[float, float], ...] | None = Field(
        None, max_length=200, description="Probability of detection per pass against |cross-track offset| as "
        "benchmarks/bench_search_scan.py measures it at this scenario's search geometry: [[edge_m, pod], ...], "
        "bin upper edges [m] strictly increasing, POD 0 beyond the last (shared.pod.PodCurve); the coverage "
        "evaluator maps it over the passes flown at the search geometry (metrics coverage.detectable.pod); "
        "null: not evaluated")
    lane_pod: float | None = Field(
        None, gt=0, le=1, description="Coverage planner: space lanes at twice the offset out to which "
        "search.pod_curve holds at least this POD, so a target anywhere between two lanes is passed within "
        "that reach (instead of the footprint with overlap; needs pod_curve)")
    lateral_accel_m_s2: float = Field(2.5, gt=0, le=20, description="Lateral acceleration bound in turns [m/s^2]")
    turn_margin_m: float = Field(30.0, ge=0, description="How far outside its sub-area a turn may go [m] "
                                 "(never into a keep-out, and with stay_inside never outside the region)")
    keep_out_clearance_m: float = Field(
        5.0, ge=0, le=100, description="Distance planned paths keep from every keep-out (and, with stay_inside, "
        "from the region's border) [m]; also the autopilots' OA_MARGIN_MAX when they route around fences")
    stay_inside: bool = Field(
        False, description="Keep all flight inside search.region_m: turns and routes never leave it, and the GCS "
        "uploads the region as an inclusion fence (every UAV must then start inside the region)")
    cell_m: float = Field(0.5, gt=0, le=0.5, description="Cell size of the coverage raster [m]")
    end: Literal["sweep", "landed", "targets_found"] = Field(
        "sweep",
        description="When the run completes: 'sweep' once every UAV has flown its last lane, "
        "'landed' once every UAV is back home and disarmed, 'targets_found' once the GCS's fleet targets "
        "(services/gcs/fleet.py) number search.expected_targets (unknown: as 'sweep', the targets found reported)",
    )
    expected_targets: int | None = Field(
        None, ge=1, le=1000, description="With end: targets_found, how many targets there are to find [count]; "
        "null: unknown (the search sweeps the whole region and reports what it found)")
    return_reserve: float | None = Field(
        0.25, gt=0, lt=1,
        description="Energy-aware return: a searching UAV leaves its sweep for home (RTL) when its charge, less "
        "1.2 times the energy to fly home at the present draw, would fall below this [fraction 0-1] "
        "(above the autopilot's BATT_LOW of 0.2, so it lands home before that failsafe; the GCS "
        "re-plans the unflown rest); null: no energy-aware return",
    )


class Gcs(_Section):
    position_m: tuple[float, float, float] = Field(
        (0.0, -10.0, 2.0), description="Ground station antenna, world ENU [m] (its network node 'gcs')"
    )
    link_timeout_s: float = Field(
        30.0, gt=0, le=3600,
        description="Simulated time the GCS waits for a UAV's first heartbeat before it gives that UAV up; "
                    "a UAV in flight is presumed lost when silent for this long past the flight time it had "
                    "left when last heard [s]",
    )
    replan: bool = Field(
        True, description="Re-plan the unflown rest of a sweep abandoned by a UAV that went tracking, landed early "
        "or was lost onto a landed UAV with charge (services/gcs/service.py)",
    )
    recovery: bool = Field(
        True, description="With cooperation on: when a handover request expires with no taker, activate a recovery "
        "UAV standing landed with charge (services/gcs/recovery.py)",
    )
    recovery_min_battery: float = Field(
        0.6, gt=0, le=1, description="Least charge of a recovery UAV [fraction 0-1]",
    )


class Geofence(_Section):
    enabled: bool = Field(True, description="Breach triggers RTL")
    radius_m: float = Field(1500.0, gt=0, description="Horizontal distance from home [m]")
    alt_max_m: float = Field(120.0, gt=0, description="Altitude above home [m]")


class Wind(_Section):
    mean_m_s: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="Mean wind, world ENU [m/s]")
    gust_std_m_s: float = Field(0.3, ge=0, le=20, description="Std. dev. of the seeded gust process [m/s]")
    gust_time_constant_s: float = Field(2.0, gt=0, description="Correlation time of the gusts [s]")


class TargetMotion(str, Enum):
    RANDOM_WAYPOINTS = "random_waypoints"
    STILL = "still"
    WAYPOINTS = "waypoints"
    RANDOM_TURNS = "random_turns"
    STOP_AND_GO = "stop_and_go"


class TargetKind(str, Enum):
    PEDESTRIAN = "pedestrian"
    VEHICLE = "vehicle"


XY = tuple[float, float]
Rgb = tuple[
    Annotated[float, Field(ge=0.0, le=1.0)], Annotated[float, Field(ge=0.0, le=1.0)],
    Annotated[float, Field(ge=0.0, le=1.0)],
]


def _check_range(rng: tuple[float, float] | None, name: str, lo_min: float = 0.0, strict: bool = False) -> None:
    """A (min, max) pair: min <= max and min >= lo_min (> lo_min when strict); the message names the field."""
    if rng is None:
        return
    lo, hi = rng
    if strict and not lo > lo_min or not strict and not lo >= lo_min:
        raise ValueError(f"{name}: min {lo} must be {'>' if strict else '>='} {lo_min}")
    if hi < lo:
        raise ValueError(f"{name}: max {hi} is below min {lo}")


def _check_box(box: tuple[XY, XY], name: str) -> None:
    (x0, y0), (x1, y1) = box
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"{name}: need x_min < x_max and y_min < y_max, got {box}")


class Target(_Section):
    """One ground target, moved kinematically by the world (no physics cost).

    Motion models (``motion``): ``still``; ``random_waypoints``: straight legs to goals drawn
    uniformly in ``area_m``; ``waypoints``: straight legs through ``waypoints_m`` (then back to
    the first when ``loop``, else it stops at the last); ``random_turns``: constant speed, the
    heading a random walk (``heading_noise_rad_per_sqrt_s``), reflected at the ``area_m`` edges;
    ``stop_and_go``: walks for a duration drawn from ``walk_s``, stands for one drawn from
    ``stand_s``, and again; it walks through ``waypoints_m`` (always looping) when given, else to
    random goals in ``area_m``. ``speed_range_m_s``, when given, draws the speed uniformly in
    [min, max] instead of ``speed_m_s``: per leg (waypoint models), per walk (stop_and_go), once
    (random_turns). Every draw comes from the scenario seed.

    Example::

        targets:
          - {motion: stop_and_go, start_m: [60, 40], walk_s: [10, 30], stand_s: [3, 15],
             speed_range_m_s: [0.8, 1.6], shirt_rgb: [0.2, 0.3, 0.8]}
          - {motion: waypoints, kind: vehicle, start_m: [0, 0], waypoints_m: [[100, 0], [100, 80]],
             speed_m_s: 8, loop: false}
    """

    motion: TargetMotion = Field(TargetMotion.RANDOM_WAYPOINTS, description="Scripted motion model")
    kind: TargetKind = Field(
        TargetKind.PEDESTRIAN,
        description="'pedestrian': articulated walking figure of height_m; 'vehicle': car, 4.5 x 1.8 x 1.5 m",
    )
    start_m: tuple[float, float] = Field((30.0, 30.0), description="Start position, world ENU x, y [m]")
    speed_m_s: float = Field(1.4, ge=0, le=40, description="Walking speed [m/s]")
    start_s: float = Field(0.0, ge=0, description="Stands at start_m until this simulated time, then moves [s]")
    speed_range_m_s: tuple[float, float] | None = Field(
        None, description="(min, max) speed drawn per leg / walk phase, overrides speed_m_s [m/s]"
    )
    area_m: tuple[tuple[float, float], tuple[float, float]] = Field(
        ((-100.0, -100.0), (100.0, 100.0)),
        description="Box the random waypoints are drawn in: ((x_min, y_min), (x_max, y_max)) [m]",
    )
    waypoints_m: tuple[XY, ...] = Field(
        (), description="'waypoints' / 'stop_and_go': goals in order, world ENU x, y [m]"
    )
    loop: bool = Field(True, description="'waypoints': after the last waypoint head for the first again")
    heading_noise_rad_per_sqrt_s: float = Field(
        0.5, ge=0, le=10,
        description="'random_turns': heading random walk, std. dev. of the heading change over 1 s "
        "[rad/sqrt(s)]",
    )
    walk_s: tuple[float, float] = Field((10.0, 30.0), description="'stop_and_go': (min, max) walk duration [s]")
    stand_s: tuple[float, float] = Field((3.0, 15.0), description="'stop_and_go': (min, max) stand duration [s]")
    height_m: float = Field(1.75, ge=1.0, le=2.3, description="Pedestrian height [m]")
    stride_m: float = Field(
        1.4, gt=0.2, le=4.0,
        description="Pedestrian gait cycle length (two steps) [m]; gait phase = distance walked / stride_m",
    )
    shirt_rgb: Rgb = Field((0.85, 0.2, 0.2), description="Pedestrian shirt / upper-body colour, linear RGB 0..1")
    trousers_rgb: Rgb = Field((0.15, 0.18, 0.35), description="Pedestrian trousers colour, RGB 0..1")
    skin_rgb: Rgb = Field((0.9, 0.75, 0.6), description="Pedestrian skin (head, hands) colour, RGB 0..1")
    vehicle_rgb: Rgb = Field((0.75, 0.75, 0.78), description="Vehicle body colour, RGB 0..1")

    @model_validator(mode="after")
    def _motion_fields(self) -> "Target":
        _check_range(self.speed_range_m_s, "speed_range_m_s")
        if self.speed_range_m_s is not None and self.speed_range_m_s[1] > 40:
            raise ValueError(f"speed_range_m_s: max {self.speed_range_m_s[1]} m/s is above 40")
        _check_range(self.walk_s, "walk_s", strict=True)
        _check_range(self.stand_s, "stand_s")
        _check_box(self.area_m, "area_m")
        if self.motion == TargetMotion.WAYPOINTS and not self.waypoints_m:
            raise ValueError("waypoints_m: motion 'waypoints' needs at least one waypoint")
        return self

    @property
    def extent_m(self) -> tuple[float, float]:
        """(height, width) [m] of the upright cylinder that stands for this target in every camera
        model (the detector's size bounds, the tracker's box-to-ground projection, the detectable
        footprint): a pedestrian is ``height_m`` tall and 0.5 m across, a vehicle 1.5 m tall and
        4.5 m long."""
        if self.kind == TargetKind.VEHICLE:
            return 1.5, 4.5
        return self.height_m, 0.5


class Tree(_Section):
    """A tree: a cylindrical trunk under an ellipsoid crown (radii r, r, 0.9 r)."""

    position_m: XY = Field(description="Trunk base, world ENU x, y [m]")
    height_m: float = Field(8.0, gt=0, le=60, description="Top of the crown above ground [m]")
    crown_radius_m: float = Field(2.5, gt=0, le=20, description="Horizontal crown radius [m]")

    @model_validator(mode="after")
    def _crown_above_ground(self) -> "Tree":
        if self.height_m < 1.8 * self.crown_radius_m + 0.5:
            raise ValueError(
                f"height_m={self.height_m} is too low for crown_radius_m={self.crown_radius_m} "
                f"(needs >= 1.8 * crown_radius_m + 0.5 m of trunk)")
        return self


class Building(_Section):
    """A building: a box standing on the ground with a roof slab."""

    position_m: XY = Field(description="Footprint centre, world ENU x, y [m]")
    size_m: tuple[float, float, float] = Field(
        (10.0, 8.0, 6.0), description="Length along its x, width along its y, height [m]"
    )
    yaw_rad: float = Field(0.0, description="Rotation of its x axis from East, counter-clockwise [rad]")

    @model_validator(mode="after")
    def _positive(self) -> "Building":
        if min(self.size_m) <= 0:
            raise ValueError(f"size_m={self.size_m} must be positive")
        return self


class Scene(_Section):
    """Static scenery for the onboard cameras (rendered only: no physics cost, UAVs fly through it).

    Objects come from the explicit lists plus ``random_trees`` / ``random_buildings`` placed
    in ``area_m`` from the seed (``seed + seed_offset``), at least ``clear_radius_m`` from
    every UAV start and target start / waypoint and from each other.

    Example::

        scene:
          trees: [{position_m: [20, 30], height_m: 9, crown_radius_m: 3}]
          buildings: [{position_m: [80, 20], size_m: [12, 8, 6], yaw_rad: 0.3}]
          random_trees: 40
          area_m: [[0, 0], [120, 80]]
    """

    trees: tuple[Tree, ...] = Field((), description="Trees at given positions")
    buildings: tuple[Building, ...] = Field((), description="Buildings at given positions")
    random_trees: int = Field(0, ge=0, le=5000, description="Trees placed at random in area_m [count]")
    random_buildings: int = Field(0, ge=0, le=500, description="Buildings placed at random in area_m [count]")
    area_m: tuple[XY, XY] = Field(
        ((-100.0, -100.0), (100.0, 100.0)),
        description="Box for random objects and ground marks: ((x_min, y_min), (x_max, y_max)) [m]",
    )
    tree_height_m: tuple[float, float] = Field((6.0, 14.0), description="(min, max) random tree height [m]")
    crown_radius_m: tuple[float, float] = Field(
        (1.5, 3.5), description="(min, max) random crown radius [m]; capped at (tree height - 0.5 m) / 1.8"
    )
    building_side_m: tuple[float, float] = Field(
        (6.0, 20.0), description="(min, max) random building length and width [m]"
    )
    building_height_m: tuple[float, float] = Field((3.0, 12.0), description="(min, max) random building height [m]")
    clear_radius_m: float = Field(
        5.0, ge=0, description="Random objects keep this far from UAV starts and target starts / waypoints [m]"
    )
    ground: Literal["grass", "checker"] = Field(
        "grass", description="Ground texture of the rendered images: seeded grass noise, or the plain checker"
    )
    ground_marks: int = Field(
        200, ge=0, le=5000, description="Random ground patches (dirt, dry grass, dark grass) in area_m [count]"
    )
    seed_offset: int = Field(2000, ge=0, description="Scenery random stream is seeded with seed + this")

    @model_validator(mode="after")
    def _ranges(self) -> "Scene":
        _check_box(self.area_m, "area_m")
        _check_range(self.tree_height_m, "tree_height_m", strict=True)
        _check_range(self.crown_radius_m, "crown_radius_m", strict=True)
        _check_range(self.building_side_m, "building_side_m", strict=True)
        _check_range(self.building_height_m, "building_height_m", strict=True)
        return self


class Tracking(_Section):
    """Onboard detection and tracking (``mtst tracker``): each listed UAV's camera is rendered, a
    cascade detects the target, a Kalman filter estimates its motion, and on a confirmed track the
    UAV's mission layer leaves the search (AUTO) to follow it in GUIDED, back to AUTO when lost."""

    enabled: bool = Field(False, description="Run the onboard trackers")
    uavs: tuple[int, ...] = Field((), description="UAVs that carry a tracker (empty: every UAV)")
    detector: Literal["cascade", "learned"] = Field(
        "learned", description="'learned': the small convolutional network of learned_model and its second "
        "stage (services/tracker/learned.py), every view, no pose needed, for the scenario's first target's kind "
        "(pedestrian or vehicle); 'cascade': the Haar/LBP cascades below with their verifier and scan band (the "
        "paper's baseline). Figures of both on held-out scene families: services/tracker/data/README.md")
    learned_model: str = Field(
        "services/tracker/data/learned_detector.onnx", description="ONNX model of the learned detector, relative "
        "to the repository root or absolute (services/tracker/training/train_learned.py)")
    learned_threshold: float | None = Field(
        None, gt=0, lt=1, description="Score a learned detection needs [0..1] (the second stage's probability "
        "when the model has one, else the heatmap value); None: the model's own (chosen on validation renders, "
        "in the JSON beside the model)")
    cascade: str | None = Field(
        "services/tracker/data/target_cascade.xml",
        description="OpenCV cascade XML of the target detector (below oblique_from_deg of gimbal pitch when "
        "cascade_oblique is set), relative to the repository root or absolute; None: no detection there",
    )
    cascade_oblique: str | None = Field(
        "services/tracker/data/target_cascade_oblique.xml",
        description="Cascade used from oblique_from_deg of gimbal pitch on (the tracking view); None: "
        "'cascade' for every view",
    )
    min_neighbors: int = Field(
        2, ge=0, le=20, description="Cascade detectMultiScale minNeighbors: raw windows a detection needs [count]")
    search_min_neighbors: int | None = Field(
        None, ge=0, le=20, description="minNeighbors of a whole-frame scan (no track yet) [count]; None: "
        "min_neighbors. Lower finds more targets and more ground texture: meant with a verifier, which rejects "
        "the texture (services/tracker/data/README.md)")
    search_stages: int | None = Field(
        None, ge=1, le=100, description="A whole-frame scan (no track yet) of the verified detector (cascade_oblique, "
        "or the only cascade) uses only the cascade's first N stages [count]; None: all of them. Fewer find more "
        "targets and more clutter: meant with a verifier (services/tracker/data/README.md)")
    search_scale_factor: float | None = Field(
        None, gt=1.0, le=2.0, description="detectMultiScale scaleFactor of a whole-frame scan (no track yet) "
        "[ratio]; None: 1.1, as scans around a track. 1.05 finds targets between two of 1.1's window scales "
        "(verified held-out recall of 30-40 px targets 0.89 -> 0.96) at about twice the scan's CPU")
    oblique_from_deg: float = Field(
        15.0, gt=0, lt=90, description="Gimbal pitch from nadir at which cascade_oblique takes over [deg]")
    search_fps: float = Field(5.0, gt=0, le=240, description="Frames processed per second while searching")
    confirm_min_age_s: float = Field(
        0.5, gt=0, le=10, description="A candidate (tentative track) is confirmed only once this old, besides its "
        "M-of-N hits [s]: clutter can pass M-of-N at 30 frames/s within a third of a second; a fast UAV sees a "
        "target in its search view for little longer")
    search_range_m: float | None = Field(
        None, gt=0, le=500, description="Farthest ground range from the UAV at which a whole-frame scan (no "
        "track yet) looks for the target and accepts a detection [m]; None: the whole image. The shipped oblique "
        "cascade was trained on targets 3-12 m ahead; beyond that it can fire on open ground texture (the paper "
        "scenario), but near the top of the wide image it also finds real targets 20-47 m away (coop_handover)")
    search_ahead_min_m: float | None = Field(
        None, ge=0, le=500, description="With search_range_m: nearest distance ahead of the camera (along its "
        "look direction) at which a whole-frame scan looks for the target [m]; None: no near limit. The scan then "
        "covers only the image rows of the ground band from here out to search_range_m. The shipped oblique "
        "cascade was trained on targets 3-12 m ahead: a UAV flying forward sees a target cross that band before "
        "it comes nearer, and the rows below it (the steep view under and behind the UAV) are most of the image")
    verifier: str | None = Field(
        None, description="Detection verifier model (.npz, services/tracker/training/train_verifier.py) that a "
        "whole-frame scan's detections of the oblique view must also pass: a linear classifier on each box's shape "
        "and colour, against false detections on ground texture; relative to the repository root or absolute; "
        "None: the cascade alone")
    verifier_threshold: float | None = Field(
        None, gt=0, lt=1, description="Probability a detection needs to pass the verifier; None: the model's own "
        "(0.971 for the shipped one). Lower keeps more targets and more false detections "
        "(train_verifier.py --thresholds; services/tracker/data/README.md)")
    track_fps: float | None = Field(
        None, gt=0, le=240, description="Frames processed per second with a track (None: camera.fps)"
    )
    lost_after_s: float = Field(3.0, gt=0, le=120, description="P: seconds without the target before giving up")
    standoff_m: float = Field(5.0, ge=0, le=100, description="Horizontal distance kept behind the target [m]")
    altitude_m: float | None = Field(None, gt=0, le=500, description="Tracking altitude (None: mission.altitude_m)")
    max_speed_m_s: float = Field(8.0, gt=0, le=30, description="Speed limit while tracking [m/s]")
    record_hz: float = Field(2.0, ge=0, le=30, description="Camera images with boxes logged to Rerun per second")
    multi_target: bool = Field(
        False, description="Track every target in view (services/tracker/mtt.py: GNN association, M-of-N, one id "
        "per track), each scenario target kind detected; the UAV follows its oldest confirmed track, and its "
        "tracker reports all of them. False: the single-target tracker (services/tracker/estimator.py)")
    mot_match_m: float = Field(
        3.0, gt=0, le=50, description="Multi-target metrics: a track matches a target within this ground distance [m]")

    @model_validator(mode="after")
    def _search_band(self) -> "Tracking":
        if self.verifier_threshold is not None and not self.verifier:
            raise ValueError("tracking.verifier_threshold needs tracking.verifier (the model it applies to)")
        if self.search_ahead_min_m is not None:
            if self.search_range_m is None:
                raise ValueError("tracking.search_ahead_min_m needs tracking.search_range_m (the far end of the "
                                 "scanned band)")
            if self.search_ahead_min_m >= self.search_range_m:
                raise ValueError(f"tracking.search_ahead_min_m={self.search_ahead_min_m:g} must be below "
                                 f"tracking.search_range_m={self.search_range_m:g}: the band would be empty")
        return self

    def tracked(self, n_uavs: int) -> tuple[int, ...]:
        if not self.enabled:
            return ()
        return self.uavs or tuple(range(1, n_uavs + 1))


class Cooperation(_Section):
    """Cooperative tracking between the UAVs (services/uav_agent/coop.py): assist requests when the
    tracking UAV loses the target for ``tracking.lost_after_s``, handover when its energy will not
    last, hand-along when the target is faster than the UAVs, and deconfliction of two UAVs on one
    target. Messages go over the radio (channel 'assist', through the network emulator when it
    runs); the GCS relays the requests it hears."""

    enabled: bool = Field(False, description="Run the assist and handover protocol on every tracked UAV")
    assist: bool = Field(True, description="Ask the neighbours for help after P s without the target")
    handover: bool = Field(True, description="Hand the track over when the flight time left will not last")
    assist_helpers: int = Field(2, ge=1, le=20, description="Helpers chosen for an assist request [count]")
    offer_window_s: float = Field(1.0, gt=0, le=30, description="Offers collected before choosing [s]")
    retry_s: float = Field(1.0, gt=0, le=30, description="Repeat period of unanswered requests and assigns [s]")
    request_retries: int = Field(3, ge=0, le=20, description="Repeats of a request or assign before giving up [count]")
    assist_search_s: float = Field(60.0, gt=0, le=3600, description="How long helpers search the prediction [s]")
    assist_ring_m: float = Field(8.0, gt=0, le=200, description="Radius growth per lap of the helpers' spiral [m]")
    max_helper_distance_m: float = Field(
        600.0, gt=0, description="Farthest a helper may be from the target estimate to offer [m]")
    min_helper_endurance_s: float = Field(
        240.0, ge=0, description="Flight time a helper needs left before the low-battery failsafe (BATT_LOW) "
        "to offer [s]")
    handover_reserve_s: float = Field(
        90.0, ge=0, description="Hand over when the flight time left before the low-battery failsafe "
        "(BATT_LOW), minus the time home, drops below this [s]")
    home_reserve_s: float | None = Field(
        0.0, description="Leave the target for home, handed over or not, when the flight time left before "
        "the low-battery failsafe (BATT_LOW), minus the time home, drops below this [s] (below "
        "handover_reserve_s). Tracking on to BATT_LOW, a UAV far from home would meet the critical "
        "failsafe (LAND where it is) on the way; null: track on")
    relieve_climb_m: float = Field(
        2.0, ge=0, le=50, description="The relieving UAV approaches this far above the tracking altitude [m] "
        "(clear of the tracking UAV; higher, a forward-looking camera sees the figure smaller)")
    target_max_speed_m_s: float = Field(
        3.0, gt=0, le=60, description="Speed cap on a lost target's predicted motion (assist and handover goals) "
        "[m/s]; raise it for vehicles and runners")
    outrun: bool = Field(
        True, description="Hand a target that outruns its tracker along to a UAV ahead on its path")
    outrun_ratio: float = Field(
        0.9, gt=0, le=2, description="Hand along when the estimated target speed reaches this fraction of "
        "tracking.max_speed_m_s ...")
    outrun_after_s: float = Field(2.0, ge=0, le=60, description="... for this long [s]")
    dedup_radius_m: float = Field(
        20.0, gt=0, le=500, description="Two UAVs' target estimates this close are the same target: only one "
        "follows it, the other goes back to its search [m]")

    @model_validator(mode="after")
    def _reserves(self) -> "Cooperation":
        if self.handover and self.home_reserve_s is not None and self.home_reserve_s >= self.handover_reserve_s:
            raise ValueError(
                f"cooperation.home_reserve_s={self.home_reserve_s:g} must be below handover_reserve_s="
                f"{self.handover_reserve_s:g}: the UAV would leave for home before it asks for a handover")
        return self


class NetworkBackend(str, Enum):
    PASSTHROUGH = "passthrough"
    NETEM = "netem"
    NS3 = "ns3"


class Network(_Section):
    backend: NetworkBackend = Field(
        NetworkBackend.PASSTHROUGH,
        description="'passthrough': the world hands every packet over at the next tick; "
        "'netem': the network emulator (802.11b, 250 m range) is the network phase; "
        "'ns3': the same service stepping ns-3's 802.11b instead of its own link model "
        "(pip install 'cf-uavs-mtst[ns3]')",
    )
    seed_offset: int = Field(1000, ge=0, description="The emulator's random stream is seeded with seed + this")
    phy: str = Field(
        "dsss_11", pattern=r"^(dsss_(1|2|5\.5|11)|ht_mcs[0-7])$",
        description="802.11 mode of every radio: dsss_1/2/5.5/11 (802.11b, Mb/s) or ht_mcs0..7 (802.11n, 20 MHz)",
    )
    fading: Literal["none", "rayleigh", "nakagami"] = Field(
        "none", description="Seeded small-scale fading on top of log-distance path loss (a soft range edge)"
    )
    nakagami_m: float = Field(1.0, ge=0.5, le=20, description="Nakagami shape m (fading: nakagami)")
    max_retries: int = Field(7, ge=0, le=30, description="Unicast MAC retransmissions before a drop [count]")
    queue_limit: int = Field(500, ge=1, le=100000, description="Per-node transmit queue length [packets]")
    queue_age_ms: float = Field(500.0, gt=0, description="Age after which a queued packet is dropped [ms]")

    @property
    def emulated(self) -> bool:
        """Whether the network-emulator service is the network phase."""
        return self.backend != NetworkBackend.PASSTHROUGH


class Rerun(_Section):
    rate_hz: float = Field(10.0, gt=0, le=1000, description="Simulated-time rate of visual logging [Hz]")
    live_camera_every: int = Field(
        2, ge=1, le=1000, description="The live viewer gets every n-th camera frame logged at tracking.record_hz "
        "(the recording's file gets every one)")
    live_camera_scale: float = Field(
        0.5, gt=0, le=1, description="Size of the live viewer's camera frames relative to the camera's resolution "
        "(the file's are full size)")


class Scenario(_Section):
    name: str = Field("unnamed", pattern=r"^[A-Za-z0-9_\-]+$", max_length=64, description="Scenario name")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="Seed of every random process in the run")
    home: Home = Field(default_factory=Home)
    uavs: Uavs = Field(default_factory=Uavs)
    timing: Timing = Field(default_factory=Timing)
    barrier: Barrier = Field(default_factory=Barrier)
    mission: Mission = Field(default_factory=Mission)
    geofence: Geofence = Field(default_factory=Geofence)
    wind: Wind = Field(default_factory=Wind)
    targets: tuple[Target, ...] = Field(default=(Target(),), description="Ground targets")
    network: Network = Field(default_factory=Network)
    rerun: Rerun = Field(default_factory=Rerun)
    camera: CameraSpec = Field(default_factory=CameraSpec)
    search: Search = Field(default_factory=Search)
    gcs: Gcs = Field(default_factory=Gcs)
    scene: Scene = Field(default_factory=Scene)
    tracking: Tracking = Field(default_factory=Tracking)
    cooperation: Cooperation = Field(default_factory=Cooperation)

    @model_validator(mode="after")
    def _cross_checks(self) -> "Scenario":
        for uid in self.mission.idle_uavs:
            if not 1 <= uid <= self.uavs.count:
                raise ValueError(f"mission.idle_uavs names UAV {uid}, but uavs.count is {self.uavs.count}")
        if self.mission.altitude_m > self.geofence.alt_max_m:
            raise ValueError(
                f"mission.altitude_m={self.mission.altitude_m} is above geofence.alt_max_m={self.geofence.alt_max_m}"
            )
        band = self.search.plan_band_m
        if band is not None and not (band[1] > band[0] and band[2] > 0):
            raise ValueError(f"search.plan_band_m={band!r}: needs far > near and a positive width [m]")
        if self.search.pod_curve is not None:
            try:
                curve = PodCurve.from_pairs(self.search.pod_curve)
            except ValueError as exc:
                raise ValueError(f"search.pod_curve: {exc}") from None
            if self.search.lane_pod is not None and curve.reach_m(self.search.lane_pod) <= 0:
                raise ValueError(f"search.lane_pod={self.search.lane_pod}: search.pod_curve's first bin is "
                                 "already below it, so no lane spacing reaches it")
        elif self.search.lane_pod is not None:
            raise ValueError("search.lane_pod needs search.pod_curve (the measured POD curve to space lanes by)")
        if self.mission.kind == MissionKind.SEARCH:
            _check_search(self)
        if self.search.expected_targets is not None and self.search.end != "targets_found":
            raise ValueError(f"search.expected_targets={self.search.expected_targets} needs search.end: targets_found")
        if self.search.end == "targets_found" and not self.tracking.enabled:
            raise ValueError("search.end: targets_found needs tracking.enabled (targets are found by the trackers)")
        for uid in self.tracking.uavs:
            if not 1 <= uid <= self.uavs.count:
                raise ValueError(f"tracking.uavs names UAV {uid}, but uavs.count is {self.uavs.count}")
        if not isinstance(self.uavs.autopilot, str) and len(self.uavs.autopilot) > self.uavs.count:
            raise ValueError(f"uavs.autopilot has {len(self.uavs.autopilot)} entries, but uavs.count is "
                             f"{self.uavs.count}")
        if len(self.uavs.battery_initial) > self.uavs.count:
            raise ValueError(f"uavs.battery_initial has {len(self.uavs.battery_initial)} entries, but uavs.count "
                             f"is {self.uavs.count}")
        for i, soc in enumerate(self.uavs.battery_initial, start=1):
            if not 0.0 < soc <= 1.0:
                raise ValueError(f"uavs.battery_initial[{i - 1}]={soc!r} (UAV {i}) must be in (0, 1]")
        if self.tracking.enabled and self.tracking.cascade is None and self.tracking.cascade_oblique is None:
            raise ValueError("tracking.cascade and tracking.cascade_oblique are both null: no detector")
        if self.cooperation.enabled and not self.tracking.enabled:
            raise ValueError("cooperation.enabled needs tracking.enabled (only tracked UAVs cooperate)")
        last = self.mission_link_port(self.uavs.count)
        if last > 65535:
            raise ValueError(f"uavs.mavlink_base_port too high for {self.uavs.count} UAVs (needs up to {last})")
        return self

    # Derived timing, in integer nanoseconds.
    @property
    def period_ns(self) -> int:
        return self.timing.sync_period_ms * 1_000_000

    @property
    def period_s(self) -> float:
        """The sync period [s]: period_ns / 1e9, computed here once for every service."""
        return self.period_ns / 1e9

    @property
    def mission_every(self) -> int:
        """Ticks per mission-link exchange (timing.mission_rate_hz; at least every tick)."""
        return max(1, int(round(1000.0 / self.timing.sync_period_ms / self.timing.mission_rate_hz)))

    @property
    def physics_dt_ns(self) -> int:
        return 1_000_000_000 // self.timing.physics_rate_hz

    @property
    def substeps(self) -> int:
        return self.period_ns // self.physics_dt_ns

    def start_positions(self) -> list[tuple[float, float]]:
        """Start (and home) position of each UAV, world ENU x, y [m]; index 0 is UAV 1."""
        lay = self.uavs.layout
        n = self.uavs.count
        ox, oy = lay.origin_m
        if lay.kind == "line":
            return [(ox + i * lay.spacing_m, oy) for i in range(n)]
        cols = max(1, int(round(n ** 0.5)))
        while cols * cols < n:
            cols += 1
        return [(ox + (i % cols) * lay.spacing_m, oy + (i // cols) * lay.spacing_m) for i in range(n)]

    def mavlink_port(self, uav_id: int) -> int:
        return self.uavs.mavlink_base_port + uav_id

    def mission_link_port(self, uav_id: int) -> int:
        """UAV ``uav_id``'s mission link (its mission layer's UDP port): base + MISSION_LINK_PORT_OFFSET + i."""
        return self.uavs.mavlink_base_port + MISSION_LINK_PORT_OFFSET + uav_id


def _polygon(points, what: str):
    from shapely.geometry import Polygon
    from shapely.validation import explain_validity

    if len(points) < 3:
        raise ValueError(f"{what}: a polygon needs at least 3 vertices, got {len(points)}")
    if len(points) > MAX_POLYGON_VERTICES:
        raise ValueError(f"{what}: {len(points)} vertices, more than the {MAX_POLYGON_VERTICES} allowed")
    poly = Polygon(points)
    if not poly.is_valid:
        raise ValueError(f"{what} is not a simple polygon: {explain_validity(poly)}")
    if poly.area <= 0:
        raise ValueError(f"{what} has zero area")
    return poly


def _check_search(sc: "Scenario") -> None:
    """Geometry that can be checked without planning: simple polygons, a camera that sees the ground.
    (Footprint size against the region and the number of UAVs it can use are checked by the planner,
    which ``mtst check`` and the launcher run before anything starts.)"""
    from shared.camera import CameraGeometryError, footprint_extent

    region = _polygon(sc.search.region_m, "search.region_m")
    if region.area > MAX_REGION_KM2 * 1e6:
        raise ValueError(f"search.region_m covers {region.area / 1e6:.4g} km^2, more than the {MAX_REGION_KM2:g} km^2 "
                         "a plan may cover")
    zones = []
    for i, zone in enumerate(sc.search.keep_out_m):
        z = _polygon(zone, f"search.keep_out_m[{i}]")
        if not region.contains(z):
            raise ValueError(f"search.keep_out_m[{i}] is not inside search.region_m")
        zones.append(z)
    if zones:
        from shapely.geometry import Point
        from shapely.ops import unary_union

        blocked = unary_union(zones)
        if region.difference(blocked).area <= 1e-9 * region.area:
            raise ValueError("search.keep_out_m covers the whole of search.region_m: nothing left to search")
        for uid, xy in enumerate(sc.start_positions(), start=1):
            for i, z in enumerate(zones):
                if z.intersects(Point(xy)):
                    raise ValueError(f"UAV {uid} starts at ({xy[0]:g}, {xy[1]:g}) m, inside search.keep_out_m[{i}]: "
                                     "a UAV cannot take off in a keep-out")
    if sc.search.stay_inside:
        from shapely.geometry import Point

        for uid, xy in enumerate(sc.start_positions(), start=1):
            if not region.covers(Point(xy)):
                raise ValueError(f"search.stay_inside: UAV {uid} starts at ({xy[0]:g}, {xy[1]:g}) m, outside "
                                 "search.region_m (its inclusion fence would refuse to arm it)")
    import math

    try:
        footprint_extent(sc.camera.model(), sc.mission.altitude_m, math.radians(sc.camera.gimbal_pitch_deg))
    except CameraGeometryError as exc:
        raise ValueError(f"camera.gimbal_pitch_deg={sc.camera.gimbal_pitch_deg}: {exc}") from None


def _format_error(exc: ValidationError, source: str) -> str:
    lines = [f"scenario {source} is invalid:"]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"  {loc}: {msg}")
    return "\n".join(lines)


def _check_tree(data: object, source: str) -> None:
    """Depth, number magnitudes and key types of the loaded YAML, without recursion."""
    stack: list[tuple[object, int, str]] = [(data, 0, "")]
    while stack:
        node, depth, where = stack.pop()
        if depth > MAX_DEPTH:
            raise ScenarioError(f"scenario {source} is invalid: nested deeper than {MAX_DEPTH} levels at "
                                f"{where or '(top level)'}")
        if isinstance(node, dict):
            for k, v in node.items():
                if not isinstance(k, str):
                    raise ScenarioError(f"scenario {source} is invalid: key {k!r} at {where or '(top level)'} "
                                        "is not a string")
                stack.append((v, depth + 1, f"{where}.{k}" if where else k))
        elif isinstance(node, list):
            stack.extend((v, depth + 1, f"{where}[{i}]") for i, v in enumerate(node))
        elif isinstance(node, float) and not abs(node) <= MAX_ABS_NUMBER:
            raise ScenarioError(f"scenario {source} is invalid:\n  {where}: {node!r} is not a finite number "
                                f"within +-{MAX_ABS_NUMBER:g}")


def parse_scenario(data: object, source: str = "<data>") -> Scenario:
    if data is None:
        data = {}
    _check_tree(data, source)
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario {source} is invalid: the top level must be a mapping, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_error(exc, source)) from None


class _ScenarioLoader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses a key given twice in one mapping."""


def _construct_mapping(loader: _ScenarioLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(None, None, f"unhashable key {key!r}",
                                                    key_node.start_mark) from None
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {seen[key].line + 1})", key_node.start_mark)
        seen[key] = key_node.start_mark
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


def _construct_int(loader: _ScenarioLoader, node: yaml.ScalarNode) -> int:
    try:
        return yaml.SafeLoader.construct_yaml_int(loader, node)
    except ValueError as exc:  # more digits than Python converts
        raise yaml.constructor.ConstructorError(None, None, f"integer of {len(node.value)} characters cannot be "
                                                f"read ({exc})", node.start_mark) from None


_ScenarioLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_ScenarioLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ScenarioError names the file and the field.

    The file must be UTF-8 YAML text of at most ``MAX_FILE_BYTES`` holding a mapping, with no key
    twice, nested at most ``MAX_DEPTH`` levels, every number finite and within ``MAX_ABS_NUMBER``.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"scenario {p}: cannot read ({exc.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"scenario {p}: larger than {MAX_FILE_BYTES // 1024} KiB; not a scenario file")
    if b"\0" in raw:
        raise ScenarioError(f"scenario {p}: a binary file (NUL byte at offset {raw.index(0)}), not YAML text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenario {p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") \
            from None
    try:
        data = yaml.load(text, Loader=_ScenarioLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ScenarioError(f"scenario {p}: not valid YAML ({exc})") from None
    except RecursionError:
        raise ScenarioError(f"scenario {p}: nested too deeply to read (more than {MAX_DEPTH} levels allowed)") \
            from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ScenarioError(f"scenario {p}: a value cannot be read: {exc}") from None
    if data is None:
        raise ScenarioError(f"scenario {p}: empty (no settings); write at least `name: <name>`")
    return parse_scenario(data, str(p))


def scenario_json_schema() -> dict:
    return Scenario.model_json_schema()
