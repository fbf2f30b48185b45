"""The cascade pipeline and the learned detector side by side on the held-out scene families.

Frames: ``render_dataset.py --split heldout`` (ground family ``patchwork``
and/or clutter family ``yard``, which no training or threshold choice saw;
scene seeds of their own); ``--regenerate`` renders them first (the same
command, so the same frames). For each detector: recall by true box height
(<10, 10-16, 16-24, 24-32, >=32 px) and view (nadir: gimbal pitch < 15 deg;
oblique), false detections per frame (by view and on the target-free frames),
and CPU per 640 x 480 frame on one core (``cv2.setNumThreads(1)``; process
CPU time of ``detect`` over ``--cpu-frames`` frames spread over the set, and
over its oblique ones alone, the minimum of ``--repeats`` repeats; rendering
and image loading excluded). Scoring:
:mod:`services.tracker.training.detection_eval`.

Detectors: ``cascade``: ``make_detector(load_scenario('scenarios/paper.yaml'))``
with ``tracking.detector: cascade`` (the paper's oblique cascade, verifier,
3-12 m band; nothing below 15 deg of pitch); ``learned``: the shipped model
for pedestrians (and, for the car target, for vehicles, scored on the cars); ``learned_proposals``: the
same scan's raw detections (the first stage's proposals, before the second stage), scored alike:
their recall is the most the second stage can keep (where recall is lost: the first stage or the
second); their false detections per frame are the second stage's work.

Usage::

    MUJOCO_GL=egl python benchmarks/eval_detector.py [--heldout build/learned/heldout] [--regenerate]
        [--json build/learned/eval.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from shared.camera import Camera  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from services.tracker.detector import FrameContext  # noqa: E402
from services.tracker.learned import DEFAULT_MODEL, LearnedDetector  # noqa: E402
from services.tracker.service import make_detector  # noqa: E402
from services.tracker.training.detection_eval import Tally, load_frames, score_frame, table  # noqa: E402

HELDOUT_CMD = ("--split", "heldout", "--seed", "90", "--frames", "1200")
SWEEP = (0.3, 0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.998, 0.999, 0.9995)  # other thresholds of the learned detector


def context(rec: dict) -> FrameContext:
    cam = Camera(hfov_rad=rec["hfov_rad"], width_px=rec["width_px"], height_px=rec["height_px"])
    return FrameContext(sim_time_ns=0, position_enu=tuple(rec["position_enu"]), yaw_rad=rec["yaw_rad"],
                        gimbal_pitch_rad=rec["gimbal_pitch_rad"], camera=cam)


def cpu_ms(det, frames, repeats: int) -> float:
    """Minimum over ``repeats`` of the mean process CPU [ms] of ``det.detect`` over ``frames``."""
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        for img, ctx in frames:
            det.detect(img, ctx)
        best = min(best, (time.process_time() - t) / len(frames) * 1e3)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--heldout", type=Path, default=ROOT / "build/learned/heldout")
    ap.add_argument("--regenerate", action="store_true", help="render the held-out frames first")
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--cpu-frames", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--limit", type=int, default=None, help="score only the first N frames")
    ap.add_argument("--no-cascade", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.regenerate:
        from services.tracker.training.render_dataset import main as render
        render([*HELDOUT_CMD, "--out", str(a.heldout)])
    cv2.setNumThreads(1)
    records = load_frames(a.heldout)[:a.limit]
    cam0 = Camera(hfov_rad=records[0]["hfov_rad"])
    sc = load_scenario(ROOT / "scenarios/paper.yaml")
    sc = sc.model_copy(update={"tracking": sc.tracking.model_copy(update={"detector": "cascade"})})
    dets = {"learned": LearnedDetector(cam0, model_path=a.model),
            "learned_vehicle": LearnedDetector(cam0, kind="vehicle", model_path=a.model)}
    if not a.no_cascade:
        dets["cascade"] = make_detector(sc)
    tallies = {k: Tally() for k in dets}
    tallies["learned_proposals"] = Tally()
    sweep_det = LearnedDetector(cam0, threshold=min(SWEEP), model_path=a.model, max_detections=50)
    sweep = {t: Tally() for t in SWEEP}
    t0 = time.time()
    cpu_set = []
    for i, r in enumerate(records):
        img = cv2.imread(r["path"], cv2.IMREAD_COLOR)
        ctx = context(r)
        for name, det in dets.items():
            boxes = [d.box_px for d in det.detect(img, ctx)]
            tallies[name].add(r, *score_frame(r, boxes, 1 if name == "learned_vehicle" else 0))
            if name == "learned":
                tallies["learned_proposals"].add(r, *score_frame(r, [d.box_px for d in det.last_scan.raw], 0))
        scored = [(d.box_px, d.score) for d in sweep_det.detect(img)]
        for t, tally in sweep.items():
            tally.add(r, *score_frame(r, [b for b, sc_ in scored if sc_ >= t], 0))
        if i % max(1, len(records) // a.cpu_frames) == 0 and len(cpu_set) < a.cpu_frames:
            cpu_set.append((img, ctx))
        if (i + 1) % 200 == 0:
            print(f"[eval_detector] {i + 1}/{len(records)} frames, {time.time() - t0:.0f} s", flush=True)
    out = {"heldout": str(a.heldout), "frames": len(records), "families": sorted({(r["ground"], r["clutter"])
                                                                                  for r in records}),
           "detectors": {}}
    for name in (*dets, "learned_proposals"):
        det = dets.get(name)
        s = tallies[name].summary()
        if name in ("learned", "cascade"):
            s["cpu_ms_per_frame"] = round(cpu_ms(det, cpu_set, a.repeats), 2)
            oblique = [(img, ctx) for img, ctx in cpu_set if ctx.gimbal_pitch_rad >= math.radians(15.0)]
            s["cpu_ms_per_oblique_frame"] = round(cpu_ms(det, oblique, a.repeats), 2) if oblique else None
        out["detectors"][name] = s
        title = {"learned": "learned (pedestrian)", "learned_vehicle": "learned (vehicle: the car target)",
                 "cascade": "cascade (paper.yaml)",
                 "learned_proposals": "learned (pedestrian), the first stage's proposals alone"}[name]
        cpu = (f", CPU {s['cpu_ms_per_frame']:.1f} ms/frame ({s['cpu_ms_per_oblique_frame']} on oblique ones; "
               f"one core, min of {a.repeats})") if "cpu_ms_per_frame" in s else ""
        print()
        print(table(s, f"{title}: recall (n) by true box height [px]; false detections per frame{cpu}; "
                       f"target-free frames {s['fp_per_frame']['target_free_frames']}"))
    print()
    print("learned (pedestrian) at other thresholds: threshold, false detections per frame, recall 10-16 px, "
          "recall >= 16 px (nadir, oblique)")
    out["learned_sweep"] = {}
    for t, tally in sweep.items():
        sm = tally.summary()
        out["learned_sweep"][str(t)] = sm
        r16 = [sm["recall"][v][">=16"]["recall"] for v in ("nadir", "oblique")]
        print(f"  {t:<6g} {sm['fp_per_frame']['all']:8.4f}  {sm['recall']['all']['10-16']['recall']}  "
              f"{sm['recall']['all']['>=16']['recall']} ({r16[0]}, {r16[1]})")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=2, default=list) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
