"""Scoring detectors on rendered frames (``render_dataset.py --split val|heldout``): recall by target
height and view, false positives per frame, and the learned detector's threshold choice.

A true target is an object of the detector's class that is not an *ignore* box;
it is found when a detection overlaps its true box at IoU >= 0.3
(:data:`services.tracker.metrics.DETECTION_MATCH_IOU`). A detection is false
when it overlaps no object of the class (ignore boxes included) at that IoU.
Height bins are of the true box's height [px]; views: nadir below 15 deg of
gimbal pitch, oblique from it on.

Usage (threshold of the learned model from the validation frames, written into
the JSON beside the model)::

    python services/tracker/training/detection_eval.py --val build/learned/val \\
        --model services/tracker/data/learned_detector.onnx --max-fp 0.005
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from services.tracker.metrics import DETECTION_MATCH_IOU, iou  # noqa: E402

HEIGHT_BINS = ((0.0, 10.0, "<10"), (10.0, 16.0, "10-16"), (16.0, 24.0, "16-24"), (24.0, 32.0, "24-32"),
               (32.0, math.inf, ">=32"))
NADIR_DEG = 15.0
THRESHOLDS = tuple(float(t) for t in np.round(np.arange(0.05, 0.96, 0.01), 2)) + (
    0.96, 0.97, 0.98, 0.99, 0.993, 0.995, 0.997, 0.998, 0.999, 0.9993, 0.9995, 0.9997, 0.9999)
CLASS_NAMES = ("pedestrian", "vehicle")


def load_frames(folder: Path) -> list[dict]:
    """The records of ``frames.json`` in ``folder``, each with its image path as ``path``."""
    meta = json.loads((Path(folder) / "frames.json").read_text())
    return [{**r, "path": str(Path(folder) / r["file"])} for r in meta["records"]]


def view_of(rec: dict) -> str:
    return "nadir" if math.degrees(rec["gimbal_pitch_rad"]) < NADIR_DEG else "oblique"


def height_bin(h: float) -> str:
    for lo, hi, name in HEIGHT_BINS:
        if lo <= h < hi:
            return name
    raise ValueError(f"height {h!r}")


def score_frame(rec: dict, boxes, cls: int) -> tuple[list[tuple[dict, bool]], int]:
    """([(true target, found)], false detections) of one frame's detection ``boxes`` (x, y, w, h) [px]."""
    objs = [o for o in rec["objects"] if o["class"] == cls]
    targets = [(o, any(iou(b, tuple(o["box"])) >= DETECTION_MATCH_IOU for b in boxes)) for o in objs if not o["ignore"]]
    false = sum(1 for b in boxes if not any(iou(b, tuple(o["box"])) >= DETECTION_MATCH_IOU for o in objs))
    return targets, false


class Tally:
    """Recall by (view, height bin) and false detections by view over many frames."""

    def __init__(self):
        self.found: dict[tuple[str, str], list[int]] = {}
        self.frames = {"nadir": 0, "oblique": 0}
        self.false = {"nadir": 0, "oblique": 0}
        self.empty_frames = 0
        self.empty_false = 0

    def add(self, rec: dict, targets, false: int) -> None:
        v = view_of(rec)
        self.frames[v] += 1
        self.false[v] += false
        if not rec["objects"]:
            self.empty_frames += 1
            self.empty_false += false
        for o, hit in targets:
            k = (v, height_bin(o["box"][3]))
            a = self.found.setdefault(k, [0, 0])
            a[0] += int(hit)
            a[1] += 1

    def recall(self, views=("nadir", "oblique"), bins=None) -> tuple[float | None, int]:
        hit = n = 0
        for (v, b), (h, t) in self.found.items():
            if v in views and (bins is None or b in bins):
                hit, n = hit + h, n + t
        return (hit / n if n else None), n

    def fp_per_frame(self, views=("nadir", "oblique")) -> float:
        n = sum(self.frames[v] for v in views)
        return sum(self.false[v] for v in views) / n if n else float("nan")

    def summary(self) -> dict:
        out = {"frames": dict(self.frames), "fp_per_frame": {v: round(self.fp_per_frame((v,)), 4)
                                                             for v in ("nadir", "oblique")}}
        out["fp_per_frame"]["all"] = round(self.fp_per_frame(), 4)
        out["fp_per_frame"]["target_free_frames"] = round(self.empty_false / self.empty_frames, 4) \
            if self.empty_frames else None
        rec = {}
        for views, vname in ((("nadir",), "nadir"), (("oblique",), "oblique"), (("nadir", "oblique"), "all")):
            row = {}
            for _, _, b in HEIGHT_BINS:
                r, n = self.recall(views, (b,))
                row[b] = {"recall": None if r is None else round(r, 4), "n": n}
            r, n = self.recall(views, (">=32", "24-32", "16-24"))
            row[">=16"] = {"recall": None if r is None else round(r, 4), "n": n}
            rec[vname] = row
        out["recall"] = rec
        return out


def table(summary: dict, title: str) -> str:
    """A plain-text table of :meth:`Tally.summary`."""
    cols = [b for _, _, b in HEIGHT_BINS] + [">=16"]
    lines = [title, f"{'view':8s}" + "".join(f"{c:>14s}" for c in cols) + f"{'FP/frame':>10s}"]
    for v in ("nadir", "oblique", "all"):
        cells = []
        for c in cols:
            x = summary["recall"][v][c]
            r = "-" if x["recall"] is None else f"{x['recall']:.3f}"
            cells.append(f"{r:>6s} ({x['n']:>4d})")
        lines.append(f"{v:8s}" + "".join(f"{c:>14s}" for c in cells) + f"{summary['fp_per_frame'][v]:>10.4f}")
    return "\n".join(lines)


def learned_scores(model: Path, records: list[dict], kind: str, floor: float = 0.05) -> list[list]:
    """Per frame, the learned detector's detections at threshold ``floor``: [(box, score)]."""
    from shared.camera import Camera
    from services.tracker.learned import LearnedDetector

    det = None
    out = []
    for r in records:
        img = cv2.imread(r["path"], cv2.IMREAD_COLOR)
        cam = Camera(hfov_rad=r["hfov_rad"], width_px=r["width_px"], height_px=r["height_px"])
        if det is None or det.camera != cam:
            det = LearnedDetector(cam, threshold=floor, kind=kind, model_path=model, max_detections=50)
        out.append([(d.box_px, d.score) for d in det.detect(img)])
    return out


def choose_threshold(records: list[dict], scored: list[list], cls: int, max_fp: float) -> tuple[float, dict]:
    """The lowest threshold (0.05-0.95 in steps of 0.01, then 0.96-0.9999: :data:`THRESHOLDS`) whose
    false detections per frame are at most ``max_fp`` (the one with the fewest if none reaches it),
    and the figures at it."""
    best = None
    for t in THRESHOLDS:
        tally = Tally()
        for r, dets in zip(records, scored):
            tally.add(r, *score_frame(r, [b for b, s in dets if s >= t], cls))
        fp = tally.fp_per_frame()
        r10 = tally.recall(bins=("10-16", "16-24", "24-32", ">=32"))[0]
        if fp <= max_fp:
            return float(t), {"fp_per_frame": round(fp, 4), "recall_ge10px": r10}
        if best is None or fp < best[1]["fp_per_frame"]:
            best = (float(t), {"fp_per_frame": round(fp, 4), "recall_ge10px": r10})
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Choose the learned detector's threshold on validation frames")
    ap.add_argument("--val", type=Path, required=True, help="render_dataset.py --split val folder")
    ap.add_argument("--model", type=Path, default=ROOT / "services/tracker/data/learned_detector.onnx")
    ap.add_argument("--max-fp", type=float, default=0.005, help="false detections per frame allowed")
    a = ap.parse_args(argv)
    records = load_frames(a.val)
    if any(r["ground"] in ("patchwork",) or r["clutter"] in ("yard",) for r in records):
        raise SystemExit("--val holds held-out families: thresholds are chosen on training families only")
    meta_path = a.model.with_suffix(".json")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta["thresholds"] = {}
    for cls, kind in enumerate(CLASS_NAMES):
        scored = learned_scores(a.model, records, kind)
        t, fig = choose_threshold(records, scored, cls, a.max_fp)
        meta["thresholds"][kind] = t
        meta.setdefault("val", {})[kind] = {**fig, "max_fp_per_frame": a.max_fp, "frames": len(records)}
        print(f"{kind}: threshold {t:g}: {fig}")
    meta["threshold"] = meta["thresholds"]["pedestrian"]
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
