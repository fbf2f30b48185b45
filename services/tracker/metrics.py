"""Tracking metrics: OTB-style precision and success plots, world-frame error, continuity, detector scores.

Boxes are ``(x, y, w, h)`` [px] (top-left corner, OpenCV image frame), None
where absent. A curve compares *candidate* boxes (estimated, predicted,
measured) with *reference* boxes (ground truth, or, as the paper does, the
measured boxes) over the frames that have a reference box; a frame whose
candidate is missing counts as a failure (centre error infinite, overlap 0).

* Precision plot: fraction of frames whose centre location error is <= the
  threshold, thresholds 0..50 px; the score is the precision at 20 px.
* Success plot: fraction of frames whose IoU is > the threshold, thresholds
  0..1 (step 0.05 for the plot); the score is the area under the continuous
  curve, which equals the mean IoU (so identical boxes give exactly 1).
* Detector: a detection matches the ground-truth box when IoU >= 0.3 (at most
  one per frame, the best); recall = frames with a match / frames with a GT
  box; false positives = unmatched detections per frame (all frames).
* Continuity: over the frames from the first matching detection on, the
  fraction with the GT box present *and* a confirmed track. Frames are taken
  as equally spaced, so fractions of frames are fractions of time.

:func:`evaluate_tracking` returns a JSON-ready dict (plain floats, lists,
None for undefined values); :func:`write_plots` draws ``precision.png`` and
``success.png`` with matplotlib's Agg canvas (no pyplot, no global backend).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

Box = tuple[float, float, float, float]

PRECISION_THRESHOLDS_PX = np.arange(0, 51, dtype=float)
SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)
PRECISION_AT_PX = 20.0
DETECTION_MATCH_IOU = 0.3
_NS = 1_000_000_000

#: (candidate, reference) pairs evaluated by :func:`evaluate_tracking`, by FrameRecord field stem.
DEFAULT_PAIRS: tuple[tuple[str, str], ...] = (
    ("estimated", "gt"), ("estimated", "measured"), ("predicted", "measured"), ("measured", "gt"))


def _check_box(box, name: str) -> np.ndarray:
    b = np.asarray(box, dtype=float)
    if b.shape != (4,) or not np.isfinite(b).all() or b[2] < 0 or b[3] < 0:
        raise ValueError(f"{name}={box!r} must be a finite (x, y, w, h) box with w, h >= 0 [px]")
    return b


def box_center(box: Box) -> np.ndarray:
    """Centre (u, v) [px] of a box."""
    b = _check_box(box, "box")
    return b[:2] + b[2:] / 2.0


def center_error_px(a: Box | None, b: Box | None) -> float:
    """Euclidean distance [px] between box centres; inf when either box is missing."""
    if a is None or b is None:
        return math.inf
    return float(np.hypot(*(box_center(a) - box_center(b))))


def iou(a: Box | None, b: Box | None) -> float:
    """Intersection over union of two boxes; 0 when either is missing or both are empty."""
    if a is None or b is None:
        return 0.0
    pa, pb = _check_box(a, "a"), _check_box(b, "b")
    iw = min(pa[0] + pa[2], pb[0] + pb[2]) - max(pa[0], pb[0])
    ih = min(pa[1] + pa[3], pb[1] + pb[3]) - max(pa[1], pb[1])
    inter = max(iw, 0.0) * max(ih, 0.0)
    union = pa[2] * pa[3] + pb[2] * pb[3] - inter
    return float(inter / union) if union > 0 else 0.0


def _pairs(candidates: Sequence[Box | None], references: Sequence[Box | None]):
    if len(candidates) != len(references):
        raise ValueError(f"candidates ({len(candidates)}) and references ({len(references)}) "
                         "must have one entry per frame")
    return [(c, r) for c, r in zip(candidates, references) if r is not None]


def precision_curve(candidates: Sequence[Box | None], references: Sequence[Box | None],
                    thresholds_px=PRECISION_THRESHOLDS_PX) -> np.ndarray:
    """Fraction of frames (with a reference) whose centre error is <= each threshold [px]."""
    pairs = _pairs(candidates, references)
    th = np.asarray(thresholds_px, dtype=float)
    if not pairs:
        return np.full(th.shape, np.nan)
    err = np.array([center_error_px(c, r) for c, r in pairs])
    return (err[None, :] <= th[:, None]).mean(axis=1)


def success_curve(candidates: Sequence[Box | None], references: Sequence[Box | None],
                  thresholds=SUCCESS_THRESHOLDS) -> np.ndarray:
    """Fraction of frames (with a reference) whose IoU is > each overlap threshold."""
    pairs = _pairs(candidates, references)
    th = np.asarray(thresholds, dtype=float)
    if not pairs:
        return np.full(th.shape, np.nan)
    ov = np.array([iou(c, r) for c, r in pairs])
    return (ov[None, :] > th[:, None]).mean(axis=1)


def precision_success(candidates: Sequence[Box | None], references: Sequence[Box | None]) -> dict:
    """Both curves and their scores for one (candidate, reference) pair: JSON-ready dict with
    ``n_frames``, ``precision_at_20px``, ``success_auc`` (mean IoU), ``precision_curve``,
    ``success_curve`` (None where no frame has a reference)."""
    pairs = _pairs(candidates, references)
    if not pairs:
        return {"n_frames": 0, "precision_at_20px": None, "success_auc": None,
                "precision_curve": None, "success_curve": None}
    err = np.array([center_error_px(c, r) for c, r in pairs])
    ov = np.array([iou(c, r) for c, r in pairs])
    return {
        "n_frames": len(pairs),
        "precision_at_20px": float((err <= PRECISION_AT_PX).mean()),
        "success_auc": float(ov.mean()),
        "precision_curve": [float(v) for v in (err[None, :] <= PRECISION_THRESHOLDS_PX[:, None]).mean(axis=1)],
        "success_curve": [float(v) for v in (ov[None, :] > SUCCESS_THRESHOLDS[:, None]).mean(axis=1)],
    }


@dataclass(frozen=True)
class FrameRecord:
    """What one camera frame produced, for evaluation.

    Boxes (x, y, w, h) [px] or None: ``gt_box_px`` the true target box (None when
    the target is not visible), ``detections_px`` every detector box,
    ``measured_box_px`` / ``predicted_box_px`` / ``estimated_box_px`` from the
    tracker. ``confirmed``: a confirmed track gave the estimate. Positions
    [m, world ENU] (x, y used): ``true_position_enu``, ``estimated_position_enu``.
    ``status``: the tracker's status this frame (see ``TrackStatus``; "" when the
    tracker did not run), ``track_id``: the confirmed track's id, or None.
    """

    sim_time_ns: int
    gt_box_px: Box | None = None
    detections_px: tuple[Box, ...] = ()
    measured_box_px: Box | None = None
    predicted_box_px: Box | None = None
    estimated_box_px: Box | None = None
    confirmed: bool = False
    true_position_enu: tuple[float, ...] | None = None
    estimated_position_enu: tuple[float, ...] | None = None
    status: str = ""
    track_id: int | None = None


def match_detections(detections: Sequence[Box], gt: Box | None) -> tuple[bool, int]:
    """(whether one detection matches ``gt`` at IoU >= 0.3, number of false positives)."""
    if gt is None:
        return False, len(detections)
    best = max((iou(d, gt) for d in detections), default=0.0)
    hit = best >= DETECTION_MATCH_IOU
    return hit, len(detections) - (1 if hit else 0)


def _seconds(ns: int | None) -> float | None:
    return None if ns is None else ns / _NS


def evaluate_tracking(frames: Sequence[FrameRecord], out_dir: str | Path | None = None,
                      start_ns: int | None = None,
                      pairs: Sequence[tuple[str, str]] = DEFAULT_PAIRS) -> dict:
    """All metrics of a run as a JSON-ready dict; with ``out_dir``, also the two plots.

    ``start_ns`` is where the time to first detection/confirmation counts from
    (default: the first frame). ``pairs`` names (candidate, reference) box
    fields by stem (``gt``, ``measured``, ``predicted``, ``estimated``).
    """
    frames = sorted(frames, key=lambda f: f.sim_time_ns)
    if not frames:
        raise ValueError("frames is empty: nothing to evaluate")
    t0 = frames[0].sim_time_ns if start_ns is None else int(start_ns)
    boxes = {stem: [getattr(f, f"{stem}_box_px") for f in frames] for stem in ("gt", "measured", "predicted",
                                                                             "estimated")}
    curves = {}
    for cand, ref in pairs:
        if cand not in boxes or ref not in boxes:
            raise ValueError(f"pairs entry {(cand, ref)!r}: stems must be among {sorted(boxes)}")
        curves[f"{cand}_vs_{ref}"] = precision_success(boxes[cand], boxes[ref])

    matches = [match_detections(f.detections_px, f.gt_box_px) for f in frames]
    n_gt = sum(1 for f in frames if f.gt_box_px is not None)
    first_det = next((i for i, (hit, _) in enumerate(matches) if hit), None)
    first_conf = next((i for i, f in enumerate(frames) if f.confirmed), None)
    if first_det is None:
        continuity = None
    else:
        after = frames[first_det:]
        continuity = sum(1 for f in after if f.gt_box_px is not None and f.confirmed) / len(after)

    err2 = [(np.asarray(f.estimated_position_enu[:2], float) - np.asarray(f.true_position_enu[:2], float)) ** 2
            for f in frames if f.estimated_position_enu is not None and f.true_position_enu is not None]
    rmse = float(math.sqrt(np.sum(err2) / len(err2))) if err2 else None

    return {
        "n_frames": len(frames),
        "n_frames_gt": n_gt,
        "curves": curves,
        "precision_thresholds_px": [float(v) for v in PRECISION_THRESHOLDS_PX],
        "success_thresholds": [float(v) for v in SUCCESS_THRESHOLDS],
        "world_rmse_m": rmse,
        "world_rmse_frames": len(err2),
        "continuity": continuity,
        "time_to_first_detection_s": (_seconds(frames[first_det].sim_time_ns - t0)
                                      if first_det is not None else None),
        "time_to_first_confirmation_s": (_seconds(frames[first_conf].sim_time_ns - t0)
                                         if first_conf is not None else None),
        "detector_recall": (sum(1 for hit, _ in matches if hit) / n_gt) if n_gt else None,
        "false_positives_per_frame": sum(fp for _, fp in matches) / len(frames),
        "detection_match_rule": f"IoU >= {DETECTION_MATCH_IOU}",
        **({"plots": [str(p) for p in write_plots({"curves": curves}, out_dir)]} if out_dir is not None else {}),
    }


def write_plots(report: dict, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``precision.png`` and ``success.png`` into ``out_dir`` from ``report["curves"]``
    (as returned by :func:`evaluate_tracking`); returns their paths."""
    from shared import plotting

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    curves = report["curves"]
    paths = []
    for kind, xs, key, score, xlabel, ylabel, title, sub in (
            ("precision", PRECISION_THRESHOLDS_PX, "precision_curve", "precision_at_20px",
             "Location error threshold [px]", "Precision", "Precision plot",
             "frames whose box centre is within the threshold [precision at 20 px]"),
            ("success", SUCCESS_THRESHOLDS, "success_curve", "success_auc",
             "Overlap threshold", "Success rate", "Success plot",
             "frames whose box overlap (IoU) exceeds the threshold [area under the curve]")):
        fig, ax = plotting.new_figure(5.5, 4.2)
        for i, (name, c) in enumerate(curves.items()):
            if c.get(key) is None:
                continue
            ax.plot(xs, c[key], color=plotting.UAV_COLORS[i % len(plotting.UAV_COLORS)], lw=1.4,
                    label=f"{name.replace('_', ' ')} [{c[score]:.3f}]")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        plotting.title(ax, title, sub)
        ax.set_xlim(float(xs[0]), float(xs[-1]))
        ax.set_ylim(0.0, 1.02)
        ax.grid(True, color=plotting.COLORS["grid"], lw=0.5)
        if ax.get_legend_handles_labels()[0]:
            plotting.legend(ax, loc="lower right" if kind == "precision" else "lower left")
        paths.append(plotting.save(fig, out / f"{kind}.png"))
    return paths[0], paths[1]


FRAME_CSV_COLUMNS = (
    "sim_time_s", "status", "track_id", "confirmed", "n_detections",
    "gt_x", "gt_y", "gt_w", "gt_h", "meas_x", "meas_y", "meas_w", "meas_h",
    "pred_x", "pred_y", "pred_w", "pred_h", "est_x", "est_y", "est_w", "est_h",
    "true_e", "true_n", "est_e", "est_n")


def write_frames_csv(frames: Sequence[FrameRecord], path: Path, append: bool = False) -> Path:
    """One row per camera frame (columns :data:`FRAME_CSV_COLUMNS`; boxes [px], positions [m,
    world ENU]; empty cells where absent), for checks and plots after the run. ``append``: add
    the rows to a file already written this way (the header only if the file is new)."""

    def box(b):
        return ["" if b is None else f"{v:.2f}" for v in (b if b is not None else (None,) * 4)]

    def xy(p):
        return ["", ""] if p is None else [f"{p[0]:.3f}", f"{p[1]:.3f}"]

    path = Path(path)
    new = not append or not path.exists()
    with path.open("w" if new else "a", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(FRAME_CSV_COLUMNS)
        for f in frames:
            w.writerow([f"{f.sim_time_ns / _NS:.3f}", f.status, "" if f.track_id is None else f.track_id,
                        int(f.confirmed), len(f.detections_px), *box(f.gt_box_px), *box(f.measured_box_px),
                        *box(f.predicted_box_px), *box(f.estimated_box_px), *xy(f.true_position_enu),
                        *xy(f.estimated_position_enu)])
    return path
