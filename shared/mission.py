"""The mission vocabulary every participant shares: mission items, flight modes, MAV_FRAME sets and
QGC WPL 110 files.

A :class:`MissionItem` is one MAVLink MISSION_ITEM_INT: the autopilot stores and flies them, the GCS
plans and uploads them, the mission layer writes and reads them as QGC WPL 110 files. The MAV_FRAME
and MAV_CMD values are MAVLink's numbers; the module imports no pymavlink (the planners stay free of
it): only :func:`has_location` reads pymavlink's command metadata, when it is first called.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

# ArduCopter custom_mode values, as HEARTBEAT reports them.
MODE_GUIDED = 4
MODE_AUTO = 3
MODE_RTL = 6
MODE_LAND = 9

# MAV_FRAME values (MAVLink common.xml; tests/test_layering.py checks them against pymavlink's).
MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_LOCAL_ENU = 0, 1, 3, 4
MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_LOCAL_OFFSET_NED = 5, 6, 7
MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED, MAV_FRAME_GLOBAL_TERRAIN_ALT = 8, 9, 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FLU = 11, 12, 20, 21


@dataclass(frozen=True)
class MissionItem:
    """One mission item in MAVLink MISSION_ITEM_INT terms.

    ``frame`` is a MAV_FRAME value; for global frames x/y are latitude and
    longitude in degrees * 1e7 (int) and z is altitude in metres (relative to
    home for MAV_FRAME_GLOBAL_RELATIVE_ALT*, AMSL for MAV_FRAME_GLOBAL*); for
    MAV_FRAME_LOCAL_ENU / LOCAL_NED x/y are metres as floats. Item 0 is home
    (ArduPilot convention): uploads include it and it is never flown.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int | float = 0
    y: int | float = 0
    z: float = 0.0
    mission_type: int = 0


GLOBAL_FRAMES = frozenset({
    MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
AMSL_FRAMES = frozenset({MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
LOCAL_FRAMES = frozenset({
    MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_ENU, MAV_FRAME_LOCAL_OFFSET_NED,
    MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_FLU,
})


def has_location(command: int) -> bool:
    """Whether a MAV_CMD's param5..7 are a location (pymavlink's command metadata)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav  # its command metadata; imported on first use

    entry = mav.enums["MAV_CMD"].get(command)
    return bool(entry is not None and getattr(entry, "has_location", False))


def item_from_mission_item_int(m) -> MissionItem:
    """MISSION_ITEM_INT -> MissionItem (see module docstring for x/y)."""
    if m.frame in LOCAL_FRAMES:
        x, y = m.x / 1e4, m.y / 1e4
    elif m.frame in GLOBAL_FRAMES and has_location(m.command):
        x, y = int(m.x), int(m.y)
    else:
        x, y = float(m.x), float(m.y)
    return MissionItem(seq=m.seq, frame=m.frame, command=m.command, current=m.current,
                       autocontinue=m.autocontinue, param1=m.param1, param2=m.param2, param3=m.param3,
                       param4=m.param4, x=x, y=y, z=m.z, mission_type=m.mission_type)


def item_from_mission_item(m) -> MissionItem:
    """MISSION_ITEM (float coordinates) -> MissionItem."""
    if m.frame in GLOBAL_FRAMES and has_location(m.command):
        x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
    else:
        x, y = float(m.x), float(m.y)
    return MissionItem(seq=m.seq, frame=m.frame, command=m.command, current=m.current,
                       autocontinue=m.autocontinue, param1=m.param1, param2=m.param2, param3=m.param3,
                       param4=m.param4, x=x, y=y, z=m.z, mission_type=m.mission_type)


def mission_item_int_fields(it: MissionItem) -> tuple[int, int]:
    """MissionItem x/y as MISSION_ITEM_INT integers."""
    if it.frame in LOCAL_FRAMES:
        return int(round(float(it.x) * 1e4)), int(round(float(it.y) * 1e4))
    return int(round(it.x)), int(round(it.y))


def mission_item_float_fields(it: MissionItem) -> tuple[float, float]:
    """MissionItem x/y as MISSION_ITEM floats."""
    if it.frame in GLOBAL_FRAMES and has_location(it.command):
        return it.x / 1e7, it.y / 1e7
    return float(it.x), float(it.y)


# ---------------------------------------------------------------------- QGC WPL 110 files
def load_qgc_wpl(path: str | Path) -> list[MissionItem]:
    """Read a QGC WPL 110 file (as written by QGroundControl, MAVProxy, Mission Planner).

    Lines: ``seq current frame command p1 p2 p3 p4 x/lat y/lon z/alt autocontinue``
    (tab or space separated, ``#`` comments allowed). Latitude/longitude of
    commands with a location in a global frame become degE7 integers.
    """
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise ValueError(f"mission file {p}: cannot read ({exc.strerror})") from None
    if not lines or lines[0].strip() != "QGC WPL 110":
        raise ValueError(f"mission file {p}: first line must be 'QGC WPL 110'")
    items: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        a = line.split()
        if len(a) != 12:
            raise ValueError(f"mission file {p}, line {n}: expected 12 values, got {len(a)}")
        try:
            seq, current, frame, command = int(a[0]), int(a[1]), int(a[2]), int(a[3])
            p1, p2, p3, p4, x, y, z = (float(v) for v in a[4:11])
            autocontinue = int(a[11])
        except ValueError as exc:
            raise ValueError(f"mission file {p}, line {n}: {exc}") from None
        if seq != len(items):
            raise ValueError(f"mission file {p}, line {n}: item {seq} out of sequence (expected {len(items)})")
        if frame in GLOBAL_FRAMES and has_location(command):
            xv: int | float = int(round(x * 1e7))
            yv: int | float = int(round(y * 1e7))
        else:
            xv, yv = x, y
        items.append(MissionItem(seq=seq, frame=frame, command=command, current=current,
                                 autocontinue=autocontinue, param1=p1, param2=p2, param3=p3, param4=p4,
                                 x=xv, y=yv, z=z))
    return items


def write_qgc_wpl(path: str | Path, items: list[MissionItem]) -> None:
    """Write mission items as a QGC WPL 110 file (item 0 should be home)."""
    out = ["QGC WPL 110"]
    for it in items:
        x, y = mission_item_float_fields(it)
        out.append("\t".join([
            str(it.seq), str(it.current), str(it.frame), str(it.command),
            *(f"{v:.8f}" for v in (it.param1, it.param2, it.param3, it.param4)),
            f"{x:.8f}", f"{y:.8f}", f"{it.z:.6f}", str(it.autocontinue),
        ]))
    Path(path).write_text("\n".join(out) + "\n")
