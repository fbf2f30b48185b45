"""Whole-frame search scans compared on simulated lane passes: what each finds and what it costs.

A UAV flies a straight lane at the scenario's mission altitude and speed with
its search camera (gimbal pitch, frame rate ``tracking.search_fps``) over the
scenario's own scene; the target walks at a random lateral offset from the
lane (out to ``--max-offset`` m), in a random direction, and the pass runs
from ``--before`` m before it to ``--after`` m past it. Every frame is rendered
once and given to each detector variant, each as the tracker builds it
(:func:`services.tracker.service.make_detector`: cascade, size bounds,
verifier), differing only in the scan:

* ``range``: ``tracking.search_range_m`` alone (the rows that can hold a
  target within that range);
* ``band``: with ``tracking.search_ahead_min_m`` as well (only the rows of the
  ground band from that far ahead out to the range);
* ``bandN``: the band with ``tracking.search_min_neighbors`` N (``--loose``,
  default 1): the cascade keeps weaker groups, for the verifier to sort out;
* ``band_sN``: the band with ``tracking.search_stages`` N (``--stages``, default
  12): only the cascade's first N stages, more targets and more clutter for the
  verifier to sort out;
* ``band_fS`` and ``band_sN_fS``: the band (and the cut cascade) with
  ``tracking.search_scale_factor`` S (``--fine``, default 1.05): window scales
  stepped more finely (0: neither variant).

Printed per variant: the passes in which the target was detected in at least
one frame and in at least two (a track needs two), split by lateral offset;
false detections per frame; detection CPU time per frame [ms] and its ratio to
``range``. Frames and poses come from ``--seed``; nothing reads the clock
except the timing.

Last, the probability of detection per pass (POD: the share of passes with at
least two detections) against the cross-track offset, in ``--pod-bin`` m bins,
and the same as a scenario's ``search.pod_curve`` (what the coverage evaluator
maps over the flown passes, :mod:`shared.pod`).
``--learned`` adds the learned detector (``tracking.detector: learned``),
``--learned-only`` runs it alone; ``--json`` writes the POD curves.

    python benchmarks/bench_search_scan.py [--passes 40] [--near 3] [--loose 1] [--stages 12] [--fine 1.05]
        [--scenario scenarios/paper.yaml] [--learned | --learned-only] [--pod-bin 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from shared.messages import TargetTruth  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from services.tracker.detector import FrameContext  # noqa: E402
from services.tracker.metrics import match_detections  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from services.tracker.service import make_detector  # noqa: E402

OFFSET_BINS = ((0.0, 4.0), (4.0, 8.0), (8.0, math.inf))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.yaml"))
    ap.add_argument("--passes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--near", type=float, default=3.0, help="search_ahead_min_m of the band variant [m]")
    ap.add_argument("--loose", type=int, default=1, help="search_min_neighbors of the bandN variant")
    ap.add_argument("--stages", type=int, default=12, help="search_stages of the band_sN variant (0: none)")
    ap.add_argument("--fine", type=float, default=1.05, help="search_scale_factor of the band_f variants (0: none)")
    ap.add_argument("--range", type=float, default=None, help="search_range_m (default: the scenario's, or 12)")
    ap.add_argument("--max-offset", type=float, default=12.0, help="largest lateral target offset [m]")
    ap.add_argument("--before", type=float, default=20.0, help="pass starts this far before the target [m]")
    ap.add_argument("--after", type=float, default=6.0, help="pass ends this far past the target [m]")
    ap.add_argument("--learned", action="store_true", help="also the learned detector (tracking.detector: learned)")
    ap.add_argument("--learned-only", action="store_true", help="only the learned detector")
    ap.add_argument("--pod-bin", type=float, default=2.0, help="width of the offset bins of the POD curve [m]")
    ap.add_argument("--json", default=None, help="write the POD curves here")
    a = ap.parse_args()
    base = load_scenario(a.scenario)
    rng_m = a.range or base.tracking.search_range_m or 12.0
    variants = {}
    mn = base.tracking.min_neighbors
    sf = base.tracking.search_scale_factor
    scans = [("range", None, mn, None, sf), ("band", a.near, mn, None, sf),
             (f"band{a.loose}", a.near, a.loose, None, sf)]
    if a.stages:
        scans.append((f"band_s{a.stages}", a.near, mn, a.stages, sf))
    if a.fine:
        scans.append((f"band_f{a.fine:g}", a.near, mn, None, a.fine))
        if a.stages:
            scans.append((f"band_s{a.stages}_f{a.fine:g}", a.near, mn, a.stages, a.fine))
    if a.learned_only:
        scans = []
    if a.learned or a.learned_only:
        tr = base.tracking.model_copy(update={"detector": "learned"})
        variants["learned"] = make_detector(base.model_copy(update={"tracking": tr}))
    for name, near, smn, stages, scale in scans:
        tr = base.tracking.model_copy(update={"search_range_m": rng_m, "search_ahead_min_m": near,
                                              "search_min_neighbors": smn, "search_stages": stages,
                                              "search_scale_factor": scale})
        variants[name] = make_detector(base.model_copy(update={"tracking": tr}))
    r = SceneRenderer(base)
    cam = r.camera
    alt, speed = base.mission.altitude_m, base.mission.speed_m_s
    pitch = math.radians(base.camera.gimbal_pitch_deg)
    dt = 1.0 / base.tracking.search_fps
    region = np.array(base.search.region_m, float)
    lo, hi = region.min(axis=0) + 30.0, region.max(axis=0) - 30.0
    gen = np.random.default_rng(a.seed)
    nu = r.n_uavs
    far = [[5000.0 + 10 * i, -5000.0, alt] for i in range(nu)]
    hits = {k: [] for k in variants}
    fp = {k: 0 for k in variants}
    cpu = {k: 0.0 for k in variants}
    offsets, frames = [], 0
    try:
        for _ in range(a.passes):
            centre = gen.uniform(lo, hi)
            yaw = float(gen.integers(4)) * math.pi / 2
            off = float(gen.uniform(-a.max_offset, a.max_offset))
            heading = float(gen.uniform(-math.pi, math.pi))
            phase0 = float(gen.random())
            fwd, left = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
            tgt0 = centre + off * left
            offsets.append(abs(off))
            n_hit = {k: 0 for k in variants}
            n_frames = int((a.before + a.after) / (speed * dt)) + 1
            for f in range(n_frames):
                t = f * dt
                uav = centre + (-a.before + speed * t) * fwd
                tgt = tgt0 + 1.4 * t * np.array([math.cos(heading), math.sin(heading)])
                tt = TargetTruth(target_id=1, tick=f, sim_time_ns=int(round(t * 1e9)),
                                 position_m=(float(tgt[0]), float(tgt[1]), 0.0),
                                 velocity_m_s=(1.4 * math.cos(heading), 1.4 * math.sin(heading), 0.0),
                                 heading_rad=heading, gait_phase=(phase0 + t) % 1.0)
                pos = [list(p) for p in far]
                pos[0] = [float(uav[0]), float(uav[1]), float(alt)]
                quat = [[1.0, 0.0, 0.0, 0.0]] * nu
                quat[0] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
                r.set_state(pos, quat, [pitch] * nu, [tt])
                img = r.render(1)
                gt = r.gt_box(1, 1)
                ctx = FrameContext(sim_time_ns=tt.sim_time_ns, position_enu=tuple(pos[0]), yaw_rad=yaw,
                                   gimbal_pitch_rad=pitch, camera=cam)
                for k, det in variants.items():
                    c0 = time.process_time()
                    dets = det.detect(img, ctx)
                    cpu[k] += time.process_time() - c0
                    hit, n_fp = match_detections([d.box_px for d in dets], gt)
                    n_hit[k] += hit
                    fp[k] += n_fp
                frames += 1
            for k in variants:
                hits[k].append(n_hit[k])
    finally:
        r.close()
    off = np.array(offsets)
    print(f"{a.passes} passes, {frames} frames at {base.tracking.search_fps:g} frames/s, {alt:g} m, {speed:g} m/s, "
          f"gimbal {base.camera.gimbal_pitch_deg:g} deg; search_range_m {rng_m:g}, band from {a.near:g} m ahead")
    head = " ".join(f"|off| {x0:g}-{x1:g} m" if math.isfinite(x1) else f"|off| >={x0:g} m" for x0, x1 in OFFSET_BINS)
    print(f"{'scan':>8} {'>=1 hit':>9} {'>=2 hits':>9}   ({head}: >=2 hits)   false/frame  detect ms CPU/frame")
    for k in variants:
        h = np.array(hits[k])
        bins = []
        for x0, x1 in OFFSET_BINS:
            sel = (off >= x0) & (off < x1)
            bins.append(f"{int((h[sel] >= 2).sum())}/{int(sel.sum())}")
        ms = 1e3 * cpu[k] / frames
        ratio = cpu[k] / cpu.get("range", cpu[k])
        print(f"{k:>8} {int((h >= 1).sum()):>5}/{len(h):<3} {int((h >= 2).sum()):>5}/{len(h):<3}   "
              f"{'  '.join(bins):<40} {fp[k] / frames:>10.3f}  {ms:8.1f} ({ratio:.2f} x range)")
    # Probability of detection per pass against cross-track offset: a pass counts when the target
    # is detected in at least two frames (what a track needs).
    edges = np.arange(0.0, a.max_offset + a.pod_bin, a.pod_bin)
    curves = {}
    print(f"\nPOD per pass (>=2 detections) by |cross-track offset| [m], {a.pod_bin:g} m bins (passes per bin)")
    print(f"{'scan':>8} " + " ".join(f"{x0:>4g}-{x1:<4g}" for x0, x1 in zip(edges[:-1], edges[1:])))
    for k in variants:
        h = np.array(hits[k])
        row, cells = [], []
        for x0, x1 in zip(edges[:-1], edges[1:]):
            sel = (off >= x0) & (off < x1)
            pod = float((h[sel] >= 2).mean()) if sel.any() else None
            row.append({"offset_m": [float(x0), float(x1)], "passes": int(sel.sum()), "pod": pod})
            cells.append(f"{'-' if pod is None else f'{pod:.2f}':>4}({int(sel.sum()):>2})")
        curves[k] = row
        print(f"{k:>8} " + " ".join(cells))
    for k in variants:  # the scenario's search.pod_curve (a bin without passes ends the curve)
        pairs = []
        for b in curves[k]:
            if b["pod"] is None:
                break
            pairs.append(f"[{b['offset_m'][1]:g}, {b['pod']:.2f}]")
        print(f"{k:>8} search.pod_curve: [{', '.join(pairs)}]")
    if a.json:
        import json

        Path(a.json).write_text(json.dumps({
            "scenario": Path(a.scenario).name, "passes": a.passes, "seed": a.seed, "frames": frames,
            "altitude_m": alt, "speed_m_s": speed, "fps": base.tracking.search_fps,
            "gimbal_pitch_deg": base.camera.gimbal_pitch_deg, "pod_per_pass": curves,
            "false_per_frame": {k: fp[k] / frames for k in variants},
            "detect_ms_per_frame": {k: 1e3 * cpu[k] / frames for k in variants}}, indent=2) + "\n")


if __name__ == "__main__":
    main()
