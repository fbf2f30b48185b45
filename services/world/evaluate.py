"""Flight quality of a finished run, from the world's true trajectories.

For the square mission each UAV's reference points are its take-off point at
mission altitude and the four corners (relative to its start position). Per
point: the closest the UAV came (``pass_distance_m``); and, while it holds
there (inside ``HOLD_RADIUS_M``, after ``SETTLE_S`` of settling), the RMS
distance to the point (``hover_rms_m``). Holding means inside HOLD_RADIUS_M and
slower than HOLD_SPEED_M_S, so the climb, the approach and the landing that
pass through a point do not count as hovering there.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shared.scenario import MissionKind, Scenario
from shared.scene import LEG_DROP_M

HOLD_RADIUS_M = 1.0
HOLD_SPEED_M_S = 0.2
SETTLE_S = 1.0


def square_points(sc: Scenario, uav_id: int) -> np.ndarray:
    """Mission reference points in world ENU. Altitudes are relative to home, and
    home is where the vehicle's reference point stood when it armed (ArduCopter)."""
    x0, y0 = sc.start_positions()[uav_id - 1]
    s, h = sc.mission.square_side_m, sc.mission.altitude_m + LEG_DROP_M
    return np.array([[x0, y0, h], [x0 + s, y0, h], [x0 + s, y0 + s, h], [x0, y0 + s, h], [x0, y0, h]])


def _holds(t_s: np.ndarray, dist: np.ndarray, speed: np.ndarray) -> list[np.ndarray]:
    """Index arrays of each contiguous hold at a point, minus the settling time."""
    inside = (dist < HOLD_RADIUS_M) & (speed < HOLD_SPEED_M_S)
    out = []
    i, n = 0, len(inside)
    while i < n:
        if not inside[i]:
            i += 1
            continue
        j = i
        while j < n and inside[j]:
            j += 1
        idx = np.arange(i, j)
        idx = idx[t_s[idx] >= t_s[i] + SETTLE_S]
        if len(idx):
            out.append(idx)
        i = j
    return out


def flight_metrics(sc: Scenario, out_dir: Path) -> dict:
    data = np.load(out_dir / "trajectory.npz")
    t_s = data["t_ns"] / 1e9
    pos = data["uav_pos"]  # (T, n, 3)
    status = json.loads((out_dir / "status_log.json").read_text()) if (out_dir / "status_log.json").exists() else []
    result: dict = {"per_uav": {}}
    final_phase = {}
    for st in status:
        final_phase[st["uav_id"]] = (st["mission_phase"], st["mode"], st["armed"])
    if sc.mission.kind != MissionKind.SQUARE:
        return result
    worst_pass, all_hover = 0.0, []
    for i in range(1, sc.uavs.count + 1):
        if i in sc.mission.idle_uavs:
            continue
        pts = square_points(sc, i)
        p = pos[:, i - 1, :]
        speed = np.zeros(len(p))
        if len(p) > 1:
            speed[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t_s)
        passes, hover_err = [], []
        for q in pts:
            d = np.linalg.norm(p - q, axis=1)
            passes.append(float(d.min()))
            for idx in _holds(t_s, d, speed):
                hover_err.append(d[idx])
        err = np.concatenate(hover_err) if hover_err else np.zeros(0)
        rms = float(np.sqrt(np.mean(err ** 2))) if err.size else None
        start = np.array([*sc.start_positions()[i - 1], 0.0])
        landed_off = float(np.linalg.norm(p[-1, :2] - start[:2]))
        result["per_uav"][str(i)] = {
            "pass_distance_m": passes,
            "hover_rms_m": rms,
            "hover_samples": int(err.size),
            "final_altitude_m": float(p[-1, 2]),
            "landing_offset_m": landed_off,
            "final_phase": final_phase.get(i, ("?", "?", None))[0],
        }
        worst_pass = max(worst_pass, max(passes))
        all_hover.append(err)
    allh = np.concatenate(all_hover) if all_hover else np.zeros(0)
    result["max_pass_distance_m"] = worst_pass
    result["hover_rms_m"] = float(np.sqrt(np.mean(allh ** 2))) if allh.size else None  # None: never held
    return result
