"""After a run with ``cooperation.enabled``: the cooperative-tracking metrics and the mission timeline.

Inputs, all in the run folder: ``coop_log.json`` (every UAV's cooperative
events, recorded by the world), ``camera_frames_uav<i>.csv`` (each tracker's
frames: whether the target's true box was in the image, and whether a
confirmed track held it), ``trajectory.npz`` (true poses and battery state of
charge per tick). Outputs: metrics.json ``coop`` and ``DIR/timeline.png``.

Definitions:

* A UAV has the target *in view* in a frame when the target's true box is in
  its image (occlusion is not subtracted) and its tracker holds a confirmed
  track; a frame stands for the time until that UAV's next frame (at most 1 s).
  ``fleet_in_view_fraction``: the share of the time from the first confirmed
  track to the end of the run during which at least one UAV had it in view.
* ``handover.gaps_s`` (and ``handover.list``, each request with its ``gap_s``): for each handover
  (low battery, and hand-along of a target too fast for its tracker: ``purpose`` 'outrun',
  counted again in ``hand_along``), the longest stretch without any UAV having the target in view
  between the request and 30 s after it closed.
* ``yields``: how often a UAV left a target it saw to another UAV that held it (deconfliction).
* Requests (one per (requester, request_id)): ``answered`` when at least one
  offer reached the requester, ``successful`` when closed ``reacquired``
  (assist) or ``handed_over`` (handover); ``via_gcs`` counts offers that came
  through the GCS's relay.
* ``energy_wh``: per UAV, the battery energy used (the sum of every drop of the state
  of charge times the capacity, so battery swaps do not hide any), the final state of charge and
  the swaps seen.
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

from shared.scenario import Scenario

log = logging.getLogger("mtst.launcher.coop_eval")

ROLES = ("search", "track", "assist", "relieve", "return")
ROLE_COLORS = {"search": "#5aa0ff", "track": "#e63c3c", "assist": "#faaa28", "relieve": "#aa5ae6",
               "return": "#8c8c8c"}
GAP_AFTER_S = 30.0
MAX_FRAME_SPAN_S = 1.0


def _frames(out: Path, uid: int) -> list[tuple[float, bool]]:
    """(time [s], target in view) of each camera frame of UAV ``uid``."""
    path = out / f"camera_frames_uav{uid}.csv"
    if not path.exists():
        return []
    with path.open() as fh:
        return [(float(r["sim_time_s"]), r["gt_x"] != "" and r["confirmed"] == "1") for r in csv.DictReader(fh)]


def in_view_intervals(frames: list[tuple[float, bool]], end_s: float) -> list[tuple[float, float]]:
    """Time intervals [s] during which one UAV had the target in view (each in-view frame holds until
    the next frame, at most MAX_FRAME_SPAN_S)."""
    out = []
    for i, (t, ok) in enumerate(frames):
        if not ok:
            continue
        nxt = frames[i + 1][0] if i + 1 < len(frames) else end_s
        t1 = min(nxt, t + MAX_FRAME_SPAN_S)
        if out and t <= out[-1][1] + 1e-9:
            out[-1] = (out[-1][0], max(out[-1][1], t1))
        else:
            out.append((t, t1))
    return out


def union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1] + 1e-9:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def longest_gap(intervals: list[tuple[float, float]], t0: float, t1: float) -> float:
    """Longest stretch of [t0, t1] not covered by the (merged, sorted) intervals [s]."""
    gap, cur = 0.0, t0
    for a, b in intervals:
        if b <= cur:
            continue
        if a >= t1:
            break
        gap = max(gap, min(a, t1) - cur)
        cur = max(cur, b)
    return max(gap, t1 - cur, 0.0)


def role_intervals(coop_log: list[dict], n_uavs: int, end_s: float) -> dict[int, list[tuple[float, float, str]]]:
    """Per UAV, (start [s], end [s], role) from its 'role' events (every UAV starts searching)."""
    out = {}
    for uid in range(1, n_uavs + 1):
        changes = [(e["t_s"], e["role"]) for e in coop_log if e["uav_id"] == uid and e["event"] == "role"]
        spans, t, role = [], 0.0, "search"
        for tc, rc in changes:
            if tc > t:
                spans.append((t, tc, role))
            t, role = tc, rc
        if end_s > t:
            spans.append((t, end_s, role))
        out[uid] = spans
    return out


def requests(coop_log: list[dict]) -> list[dict]:
    reqs: dict[tuple[int, int], dict] = {}
    for e in coop_log:
        rid = e.get("request_id")
        if rid is None:
            continue
        if e["event"] == "request_opened":
            reqs[(e["uav_id"], rid)] = {"requester": e["uav_id"], "request_id": rid, "purpose": e["purpose"],
                                        "opened_s": e["t_s"], "closed_s": None, "outcome": None, "offers": [],
                                        "offers_via_gcs": 0, "helpers": [], "by": None}
        r = reqs.get((e["uav_id"], rid))
        if r is None:
            continue
        if e["event"] == "offer_received":
            r["offers"].append(e["responder"])
            r["offers_via_gcs"] += e.get("via") == "gcs"
        elif e["event"] == "request_closed":
            r.update(closed_s=e["t_s"], outcome=e["outcome"], helpers=e.get("helpers", []), by=e.get("by"))
    # Who heard each request (directly or through the GCS).
    for e in coop_log:
        if e["event"] == "request_heard":
            r = reqs.get((e["requester"], e["request_id"]))
            if r is not None:
                r.setdefault("heard_by", {})[str(e["uav_id"])] = e.get("via", "direct")
    return [reqs[k] for k in sorted(reqs, key=lambda k: (reqs[k]["opened_s"], k))]


def evaluate(sc: Scenario, out: Path, end_s: float) -> dict:
    coop_log = json.loads((out / "coop_log.json").read_text()) if (out / "coop_log.json").exists() else []
    n = sc.uavs.count
    per_uav_iv = {uid: in_view_intervals(_frames(out, uid), end_s) for uid in range(1, n + 1)}
    fleet = union([iv for ivs in per_uav_iv.values() for iv in ivs])
    first = fleet[0][0] if fleet else None
    in_view_s = sum(b - a for a, b in fleet)
    reqs = requests(coop_log)
    handovers = []
    for r in reqs:
        if r["purpose"] not in ("handover", "outrun"):
            continue
        t1 = (r["closed_s"] if r["closed_s"] is not None else end_s) + GAP_AFTER_S
        h = dict(r, gap_s=round(longest_gap(fleet, r["opened_s"], min(t1, end_s)), 3))
        handovers.append(h)
    assists = [r for r in reqs if r["purpose"] == "assist"]
    energy = {}
    traj = out / "trajectory.npz"
    if traj.exists():
        with np.load(traj) as z:
            if "battery_soc" in z.files and len(z["battery_soc"]):
                soc = z["battery_soc"]
                cap = sc.uavs.airframe.battery_capacity_wh
                # Every drop of charge counts: a battery swap (uavs.battery_swap_s) raises it again.
                used = np.maximum(-np.diff(soc, axis=0), 0.0).sum(axis=0) if len(soc) > 1 else np.zeros(soc.shape[1])
                energy = {str(i + 1): {"energy_used_wh": round(float(used[i]) * cap, 3),
                                       "soc_initial": round(float(soc[0, i]), 4),
                                       "soc_final": round(float(soc[-1, i]), 4),
                                       "battery_swaps": int(np.sum(np.diff(soc[:, i]) > 0.05))}
                          for i in range(soc.shape[1])}
    roles = role_intervals(coop_log, n, end_s)
    res = {
        "requests": reqs,
        "assist": {"sent": len(assists), "answered": sum(1 for r in assists if r["offers"]),
                   "successful": sum(1 for r in assists if r["outcome"] == "reacquired"),
                   "expired": sum(1 for r in assists if r["outcome"] == "expired")},
        "handover": {"attempted": len(handovers), "succeeded": sum(1 for h in handovers
                                                                  if h["outcome"] == "handed_over"),
                     "gaps_s": [h["gap_s"] for h in handovers], "list": handovers},
        "hand_along": {"attempted": sum(1 for h in handovers if h["purpose"] == "outrun"),
                       "succeeded": sum(1 for h in handovers if h["purpose"] == "outrun"
                                        and h["outcome"] == "handed_over"),
                       "gaps_s": [h["gap_s"] for h in handovers if h["purpose"] == "outrun"]},
        "yields": sum(1 for e in coop_log if e["event"] == "yield"),
        "offers_via_gcs": sum(r["offers_via_gcs"] for r in reqs),
        "fleet_first_in_view_s": first,
        "fleet_in_view_s": round(in_view_s, 3),
        "fleet_in_view_fraction": round(in_view_s / (end_s - first), 4) if first is not None and end_s > first
        else None,
        "in_view_s_by_uav": {str(u): round(sum(b - a for a, b in ivs), 3) for u, ivs in per_uav_iv.items()},
        "time_in_role_s": {str(u): {role: round(sum(b - a for a, b, r in spans if r == role), 3) for role in ROLES}
                           for u, spans in roles.items()},
        "energy": energy,
    }
    try:
        res["timeline_png"] = str(write_timeline(roles, per_uav_iv, reqs, out / "timeline.png", end_s))
    except Exception as exc:  # the numbers above are kept
        log.exception("timeline plot failed")
        res["timeline_png"] = f"failed: {type(exc).__name__}: {exc}"
    return res


def write_timeline(roles, in_view, reqs, path: Path, end_s: float) -> Path:
    """Mission timeline: one row per UAV, its role over time, a black line while it has the target in
    view; requests marked where they were opened (A assist, H handover, O hand-along) and closed."""
    from matplotlib.patches import Patch

    from shared import plotting

    n = len(roles)
    fig, ax = plotting.new_figure(10, 2.0 + 0.55 * n)
    for uid, spans in roles.items():
        for a, b, role in spans:
            ax.barh(uid, b - a, left=a, height=0.6, color=ROLE_COLORS.get(role, "#000000"))
        for a, b in in_view.get(uid, []):
            ax.plot([a, b], [uid + 0.38, uid + 0.38], color="black", lw=2)
    for r in reqs:
        mark = {"assist": "A", "outrun": "O"}.get(r["purpose"], "H")
        ax.annotate(mark, (r["opened_s"], r["requester"] - 0.42), ha="center", fontsize=8)
        if r["closed_s"] is not None:
            ax.annotate(f"{mark}:{(r['outcome'] or '')[:4]}", (r["closed_s"], r["requester"] - 0.42), ha="left",
                        fontsize=7)
    ax.set_yticks(list(roles))
    ax.set_yticklabels([f"UAV {u}" for u in roles])
    ax.set_xlim(0, end_s)
    ax.set_xlabel("simulated time [s]")
    ax.invert_yaxis()
    ax.grid(True, axis="x", color=plotting.COLORS["grid"], lw=0.5)
    ax.set_axisbelow(True)
    plotting.legend(ax, [Patch(color=c, label=r) for r, c in ROLE_COLORS.items()]
                    + [Patch(color="black", label="target in view")], loc="upper left",
                    bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    plotting.title(ax, "Mission timeline", "each UAV's role over the run; requests opened and closed: "
                   "A assist, H handover, O hand-along")
    return plotting.save(fig, path)
