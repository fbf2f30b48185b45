"""Evaluate a target cascade on the held-out renders of :mod:`make_dataset` (``--split heldout``).

The detector is :class:`services.tracker.detector.CascadeDetector` as the
tracker builds it (defaults: scale factor 1.1, 2 neighbours (tracking.min_neighbors), size bounds
from the frame's altitude and gimbal pitch through :class:`FrameContext`,
equalised grey image). A frame's target is found when one detection overlaps
its true box at IoU >= 0.3 (:func:`services.tracker.metrics.match_detections`);
every other detection is a false positive.

Reported, per subset (``mixed``: the training distribution, 8-15 m, gimbal 0-50
deg; ``nadir10``: 10 m nadir, target anywhere; ``track10``: 10 m, gimbal 25-60
deg, target 4-9 m ahead) and overall:

* recall over the frames with the target, false positives per frame (all
  frames, and target-free frames alone), detection time [ms per frame];
* recall by target size in the image (the longer side of its true box [px]:
  <20, 20-30, 30-40, >=40);
* recall by image region of the box centre (normalised Chebyshev distance
  from the image centre: ``centre`` < 0.4, ``middle`` 0.4-0.7, ``edge`` >= 0.7);
* the detection-effective footprint (``nadir10``): recall by ground offset of
  the target from the point under the UAV (4 m cells, forward = the image's up,
  right = its right; the camera footprint is 31 x 23 m), the area of the cells
  with recall >= 0.9 (cells with at least 4 frames), and ``r90``: the radius
  within which every 2 m ring has recall >= 0.9.

Usage::

    python services/tracker/training/evaluate.py build/cascade/heldout [--cascade XML] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from shared.camera import Camera  # noqa: E402
from services.tracker.detector import CascadeDetector, FrameContext, SearchWindow, TargetExtent, ViewSwitchingDetector  # noqa: E402
from services.tracker.metrics import DETECTION_MATCH_IOU, iou, match_detections  # noqa: E402

DEFAULT_CASCADE = ROOT / "services/tracker/data/target_cascade.xml"
SIZE_BINS = ((0, 20, "<20"), (20, 30, "20-30"), (30, 40, "30-40"), (40, math.inf, ">=40"))
REGION_BINS = ((0.0, 0.4, "centre"), (0.4, 0.7, "middle"), (0.7, math.inf, "edge"))
CELL_M = 4.0
RING_M = 2.0
FOOTPRINT_RECALL = 0.9
MIN_CELL_FRAMES = 4


def _rate(hits: list[bool]) -> float | None:
    return float(np.mean(hits)) if hits else None


def _fmt(v: float | None, digits: int = 2) -> str:
    return "  -  " if v is None else f"{v:.{digits}f}"


def evaluate(heldout_dir: Path, cascade: Path, scale_factor: float = 1.1, min_neighbors: int = 2,
             subsets: tuple[str, ...] | None = None, limit: int | None = None,
             cascade_oblique: Path | None = None, oblique_from_deg: float = 15.0,
             min_neighbors_oblique: int | None = None, tracking_window_m: float | None = None) -> dict:
    meta = json.loads((heldout_dir / "heldout.json").read_text())
    cam_kw = meta.get("camera", {})
    cam = Camera(hfov_rad=cam_kw.get("hfov_rad", 2.0), width_px=cam_kw.get("width_px", 640),
                 height_px=cam_kw.get("height_px", 480))
    det = CascadeDetector(cascade, scale_factor, min_neighbors)
    if cascade_oblique is not None:  # as the tracker builds it (services.tracker.service.make_detector)
        mn = min_neighbors if min_neighbors_oblique is None else min_neighbors_oblique
        det = ViewSwitchingDetector(det, CascadeDetector(cascade_oblique, scale_factor, mn),
                                    math.radians(oblique_from_deg))
    frames = [f for f in meta["frames"] if subsets is None or f["subset"] in subsets]
    if limit:
        frames = frames[:limit]
    rows = []
    for f in frames:
        img = cv2.imread(str(heldout_dir / f["file"]), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(heldout_dir / f["file"])
        ctx = FrameContext(0, tuple(f["uav_position_enu"]), f["yaw_rad"], f["gimbal_pitch_rad"], cam)
        window = None
        if tracking_window_m is not None and f.get("target_position_enu"):
            # Tracking mode: the search window the tracker uses around a prediction, here the true
            # position with a 3-sigma uncertainty of tracking_window_m (services.tracker.service).
            xy = f["target_position_enu"][:2]
            box = TargetExtent().box_px(xy, ctx)
            if box is not None:
                dist = math.dist((xy[0], xy[1], 0.0), ctx.position_enu)
                fx = cam.width_px / 2.0 / math.tan(cam.hfov_rad / 2.0)
                window = SearchWindow.around(box, ctx, margin_px=tracking_window_m * fx / max(dist, 1.0) + 8.0)
        t = time.perf_counter()
        dets = det.detect(img, ctx, window)
        ms = (time.perf_counter() - t) * 1e3
        gt = tuple(f["gt_box_px"]) if f["gt_box_px"] else None
        boxes = [d.box_px for d in dets]
        hit, fp = match_detections(boxes, gt)
        row = {"subset": f["subset"], "hit": hit, "fp": fp, "ms": ms, "has_target": gt is not None,
               "best_iou": max((iou(b, gt) for b in boxes), default=0.0) if gt else None}
        if gt:
            x, y, w, h = gt
            cu, cv = x + w / 2.0, y + h / 2.0
            row["size_px"] = max(w, h)
            row["region_r"] = max(abs(cu - cam.width_px / 2) / (cam.width_px / 2),
                                  abs(cv - cam.height_px / 2) / (cam.height_px / 2))
            row["forward_m"] = f.get("target_forward_m")
            row["right_m"] = f.get("target_right_m")
        rows.append(row)
    nadir = det.nadir if isinstance(det, ViewSwitchingDetector) else det
    report = {"cascade": str(cascade), "cascade_oblique": str(cascade_oblique) if cascade_oblique else None,
              "heldout": str(heldout_dir), "heldout_seed": meta.get("seed"), "tracking_window_m": tracking_window_m,
              "detector": {"scale_factor": scale_factor, "min_neighbors": min_neighbors,
                           "window_px": list(nadir.window_size_px), "size_margin": list(nadir.size_margin),
                           **({"oblique_window_px": list(det.oblique.window_size_px),
                               "oblique_from_deg": oblique_from_deg,
                               "min_neighbors_oblique": det.oblique.min_neighbors}
                              if isinstance(det, ViewSwitchingDetector) else {})},
              "match_rule": f"IoU >= {DETECTION_MATCH_IOU}", "subsets": {}}
    names = sorted({r["subset"] for r in rows}, key=lambda n: ["mixed", "nadir10", "track10"].index(n)
                   if n in ("mixed", "nadir10", "track10") else 9)
    for name in [*names, "all"]:
        rs = [r for r in rows if name == "all" or r["subset"] == name]
        report["subsets"][name] = summarise(rs)
    nadir = [r for r in rows if r["subset"] == "nadir10" and r["has_target"]]
    if nadir:
        report["footprint_nadir10"] = footprint(nadir, cam)
    return report


def summarise(rs: list[dict]) -> dict:
    tgt = [r for r in rs if r["has_target"]]
    empty = [r for r in rs if not r["has_target"]]
    ms = np.array([r["ms"] for r in rs]) if rs else np.array([np.nan])
    out = {
        "frames": len(rs), "frames_with_target": len(tgt), "target_free_frames": len(empty),
        "recall": _rate([r["hit"] for r in tgt]),
        "fp_per_frame": float(np.mean([r["fp"] for r in rs])) if rs else None,
        "fp_per_target_free_frame": float(np.mean([r["fp"] for r in empty])) if empty else None,
        "ms_per_frame_mean": float(np.mean(ms)), "ms_per_frame_p95": float(np.percentile(ms, 95)),
        "recall_by_size_px": {}, "recall_by_region": {},
    }
    for lo, hi, label in SIZE_BINS:
        b = [r["hit"] for r in tgt if lo <= r["size_px"] < hi]
        out["recall_by_size_px"][label] = {"n": len(b), "recall": _rate(b)}
    for lo, hi, label in REGION_BINS:
        b = [r["hit"] for r in tgt if lo <= r["region_r"] < hi]
        out["recall_by_region"][label] = {"n": len(b), "recall": _rate(b)}
    return out


def footprint(rows: list[dict], cam: Camera, altitude_m: float = 10.0) -> dict:
    """Recall over the ground around the nadir point (10 m nadir frames)."""
    half_r = altitude_m * math.tan(cam.hfov_rad / 2)
    half_f = altitude_m * math.tan(cam.vfov_rad / 2)
    nx, ny = math.ceil(half_r / CELL_M), math.ceil(half_f / CELL_M)
    cells = []
    area = 0.0
    for iy in range(ny - 1, -ny - 1, -1):  # forward (image up) first
        line = []
        for ix in range(-nx, nx):
            b = [r["hit"] for r in rows if ix * CELL_M <= r["right_m"] < (ix + 1) * CELL_M
                 and iy * CELL_M <= r["forward_m"] < (iy + 1) * CELL_M]
            rec = _rate(b)
            line.append({"right_m": [ix * CELL_M, (ix + 1) * CELL_M], "forward_m": [iy * CELL_M, (iy + 1) * CELL_M],
                         "n": len(b), "recall": rec})
            if rec is not None and len(b) >= MIN_CELL_FRAMES and rec >= FOOTPRINT_RECALL:
                # Only the part of the cell inside the camera footprint counts.
                w = max(0.0, min((ix + 1) * CELL_M, half_r) - max(ix * CELL_M, -half_r))
                h = max(0.0, min((iy + 1) * CELL_M, half_f) - max(iy * CELL_M, -half_f))
                area += w * h
        cells.append(line)
    rings = []
    r90 = 0.0
    ok = True
    dist = np.array([math.hypot(r["right_m"], r["forward_m"]) for r in rows])
    for k in range(int(math.ceil(dist.max() / RING_M)) if len(dist) else 0):
        b = [r["hit"] for r, d in zip(rows, dist) if k * RING_M <= d < (k + 1) * RING_M]
        rec = _rate(b)
        rings.append({"r_m": [k * RING_M, (k + 1) * RING_M], "n": len(b), "recall": rec})
        if ok and rec is not None and rec >= FOOTPRINT_RECALL:
            r90 = (k + 1) * RING_M
        elif b:
            ok = False
    inside = [r["hit"] for r, d in zip(rows, dist) if d < r90]
    return {"altitude_m": altitude_m, "camera_footprint_m": [2 * half_r, 2 * half_f],
            "camera_footprint_area_m2": 4 * half_r * half_f, "cell_m": CELL_M,
            "effective_area_m2": area, "effective_fraction": area / (4 * half_r * half_f),
            "r90_m": r90, "recall_within_r90": _rate(inside), "rings": rings, "cells": cells}


def print_report(rep: dict) -> None:
    d = rep["detector"]
    print(f"cascade {rep['cascade']}  window {d['window_px'][0]}x{d['window_px'][1]}  "
          f"scaleFactor {d['scale_factor']}  minNeighbors {d['min_neighbors']}  match {rep['match_rule']}")
    sizes = [b[2] for b in SIZE_BINS]
    regions = [b[2] for b in REGION_BINS]
    head = (f"{'subset':8} {'frames':>6} {'tgt':>4} {'recall':>6} {'FP/fr':>6} {'FP/empty':>8} {'ms':>5} | "
            + " ".join(f"{s:>6}" for s in sizes) + " | " + " ".join(f"{s:>6}" for s in regions))
    print(head)
    print("-" * len(head))
    for name, s in rep["subsets"].items():
        print(f"{name:8} {s['frames']:6d} {s['frames_with_target']:4d} {_fmt(s['recall']):>6} "
              f"{_fmt(s['fp_per_frame']):>6} {_fmt(s['fp_per_target_free_frame']):>8} "
              f"{s['ms_per_frame_mean']:5.1f} | "
              + " ".join(f"{_fmt(s['recall_by_size_px'][k]['recall']):>6}" for k in sizes) + " | "
              + " ".join(f"{_fmt(s['recall_by_region'][k]['recall']):>6}" for k in regions))
    print("  (size bins: longer side of the true box [px]; regions: box centre's normalised distance from "
          "the image centre <0.4 / 0.4-0.7 / >=0.7)")
    s = rep["subsets"]["all"]
    print("  frames per size bin: " + ", ".join(f"{k} {v['n']}" for k, v in s["recall_by_size_px"].items())
          + "; per region: " + ", ".join(f"{k} {v['n']}" for k, v in s["recall_by_region"].items()))
    fp = rep.get("footprint_nadir10")
    if fp:
        print(f"\ndetection-effective footprint at {fp['altitude_m']:.0f} m nadir (camera footprint "
              f"{fp['camera_footprint_m'][0]:.1f} x {fp['camera_footprint_m'][1]:.1f} m): "
              f"{fp['effective_area_m2']:.0f} m^2 with recall >= {FOOTPRINT_RECALL} "
              f"({100 * fp['effective_fraction']:.0f} % of it); r90 = {fp['r90_m']:.0f} m "
              f"(recall {_fmt(fp['recall_within_r90'])} inside)")
        print("  recall by ground cell (rows: forward, top = ahead; columns: right) [n frames]:")
        for line in fp["cells"]:
            print(f"  {line[0]['forward_m'][0]:+5.0f}..{line[0]['forward_m'][1]:+3.0f} m "
                  + " ".join(f"{_fmt(c['recall'])}[{c['n']:2d}]" for c in line))
        print("  right:        " + " ".join(f"{c['right_m'][0]:+4.0f}..{c['right_m'][1]:+3.0f}"
                                         for c in fp["cells"][0]))
        print("  recall by ground distance from nadir: "
              + ", ".join(f"{r['r_m'][0]:.0f}-{r['r_m'][1]:.0f} m {_fmt(r['recall'])} ({r['n']})"
                          for r in fp["rings"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("heldout", type=Path, help="held-out directory (make_dataset.py --split heldout)")
    ap.add_argument("--cascade", type=Path, default=DEFAULT_CASCADE)
    ap.add_argument("--cascade-oblique", type=Path, default=None,
                    help="cascade for gimbal pitch >= --oblique-from-deg (the tracker's pair)")
    ap.add_argument("--oblique-from-deg", type=float, default=15.0)
    ap.add_argument("--min-neighbors-oblique", type=int, default=None)
    ap.add_argument("--tracking-window", type=float, default=None, metavar="SIGMA3_M",
                    help="tracking mode: detect only in the tracker's search window around the true target "
                         "position with this 3-sigma uncertainty [m] (frames with the target only)")
    ap.add_argument("--scale-factor", type=float, default=1.1)
    ap.add_argument("--min-neighbors", type=int, default=2)
    ap.add_argument("--subset", action="append", help="only these subsets (repeatable)")
    ap.add_argument("--limit", type=int, default=None, help="first N frames only")
    ap.add_argument("--json", type=Path, default=None, help="write the report here")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)  # time one core, as each onboard tracker gets
    rep = evaluate(a.heldout, a.cascade, a.scale_factor, a.min_neighbors,
                   tuple(a.subset) if a.subset else None, a.limit, a.cascade_oblique, a.oblique_from_deg,
                   a.min_neighbors_oblique, a.tracking_window)
    print_report(rep)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(rep, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
