"""Coverage evaluation time for a paper-sized run: the many-frames path against the per-frame one.

    python benchmarks/bench_coverage_eval.py [--scenario scenarios/paper.yaml] [--duration 2319]
                                             [--old-window 60] [--chunk 10]

The trajectory is synthesised from the scenario's own search plan (scenarios/paper.yaml: 9 UAVs,
10 m, 8 m/s, the camera at 30 frames/s and 30 degrees from nadir): each UAV climbs from its start
point at 2 m/s, flies to its first plan point and along its plan at the mission speed, then back
along it reversed, and so on until ``--duration`` seconds of simulated time (2319 s: the last whole
paper run), sampled at the sync period (20 ms). Heading along the velocity, gimbal at the
scenario's pitch. Every frame is airborne, so this is the paper run's work or more.

Printed, wall clock on this machine:

* new, whole run: :meth:`SearchEvaluation.run` on the whole trajectory (what a replay costs);
* new, during the run: the same frames fed every ``--chunk`` seconds of simulated time as the world
  does (:meth:`SearchEvaluation.advance`), the sum of the calls and the last call (what is left
  after the run's last tick);
* old: the per-frame definition (:meth:`SearchEvaluation.run_reference`) on a ``--old-window``
  seconds window from the middle of the run (it is too slow for the whole one), scaled by the frame
  count to the whole run, and the new path on the same window, with the cells the two disagree on;
* coverage.png for the whole run, and trajectory.npz (the other large step of the world's results
  after the last tick).

Numbers only: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from shared.scenario import load_scenario  # noqa: E402
from services.gcs.search import plan_search  # noqa: E402
from services.world.search_eval import SearchEvaluation, detectable_footprint  # noqa: E402

CLIMB_M_S = 2.0


def synth_trajectory(sc, plan, duration_s: float) -> tuple[np.ndarray, ...]:
    """(t_ns (T,), pos (T, n, 3), quat (T, n, 4) wxyz, gimbal (T, n)) as the world records them."""
    period_ns = sc.period_ns
    t_ns = np.arange(0, int(round(duration_s * 1e9)) // period_ns + 1, dtype=np.int64) * period_ns
    t = t_ns / 1e9
    n = len(plan.tasks)
    pos = np.empty((len(t), n, 3))
    yaw = np.empty((len(t), n))
    alt = plan.altitude_m
    for i, (task, start) in enumerate(zip(plan.tasks, sc.start_positions())):
        wp = np.asarray(task.plan.waypoints, dtype=float)
        loop = np.concatenate([wp, wp[-2::-1]])  # there and back
        reps = int(math.ceil(duration_s * plan.speed_m_s / max(1.0, task.plan.path_length_m))) + 1
        xy = np.concatenate([np.asarray(start, dtype=float)[None, :], np.tile(loop, (reps, 1))])
        seg = np.hypot(*np.diff(xy, axis=0).T)
        keep = np.concatenate([[True], seg > 1e-9])
        xy = xy[keep]
        seg = np.hypot(*np.diff(xy, axis=0).T)
        t_climb = alt / CLIMB_M_S
        knots = t_climb + np.concatenate([[0.0], np.cumsum(seg / plan.speed_m_s)])
        pos[:, i, 0] = np.interp(t, knots, xy[:, 0])
        pos[:, i, 1] = np.interp(t, knots, xy[:, 1])
        pos[:, i, 2] = np.minimum(alt, 0.05 + CLIMB_M_S * t)
        heading = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
        k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(heading) - 1)
        yaw[:, i] = heading[k]
    quat = np.zeros((len(t), n, 4))
    quat[..., 0] = np.cos(yaw / 2)
    quat[..., 3] = np.sin(yaw / 2)
    gimbal = np.full((len(t), n), plan.gimbal_pitch_rad)
    return t_ns, pos, quat, gimbal


def new_eval(sc, plan, detectable) -> SearchEvaluation:
    return SearchEvaluation(plan, sc.search.cell_m, detectable)


class Clock:
    """Wall and process CPU time of a block [s] (the CPU time is what a loaded machine does not inflate)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w0, time.process_time() - self.c0

    def __str__(self) -> str:
        return f"{self.wall:7.2f} s wall, {self.cpu:7.2f} s CPU"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default=str(Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"))
    ap.add_argument("--duration", type=float, default=2319.0, help="simulated seconds [s]")
    ap.add_argument("--old-window", type=float, default=60.0, help="seconds of the run the old path evaluates")
    ap.add_argument("--chunk", type=float, default=10.0, help="simulated seconds between calls during the run")
    args = ap.parse_args()

    sc = load_scenario(args.scenario)
    plan = plan_search(sc)
    t_ns, pos, quat, gimbal = synth_trajectory(sc, plan, args.duration)
    n_frames = int(math.ceil((t_ns[-1] + 1.0) / (1e9 / plan.camera.fps))) * pos.shape[1]
    print(f"scenario {sc.name}: {pos.shape[1]} UAVs, {args.duration:g} s at {plan.camera.fps:g} frames/s = "
          f"{n_frames} camera frames, gimbal {math.degrees(plan.gimbal_pitch_rad):g} deg, "
          f"grid {plan.region.bounds} at {sc.search.cell_m} m")

    # One detectable-footprint model for every evaluation: its per-altitude and pitch traces are
    # computed once (warmed here; a run computes each once too).
    det = detectable_footprint(sc, plan.camera)
    new_eval(sc, plan, det).run(t_ns[:1000], pos[:1000], quat[:1000], gimbal[:1000])

    ev = new_eval(sc, plan, det)
    with Clock() as whole:
        ev.run(t_ns, pos, quat, gimbal)
    res = ev.metrics(t_ns, pos)
    print(f"new, whole run at the end:      {whole}  (coverage {100 * res['fraction']:.3f} %, "
          f"detectable {100 * res['detectable']['fraction']:.3f} %, {res['camera_frames']} frames)")

    inc = new_eval(sc, plan, det)
    every = max(1, int(round(args.chunk * 1e9 / sc.period_ns)))
    start, calls = 0, 0
    with Clock() as during:
        for end in range(every, len(t_ns), every):
            start += inc.advance(t_ns[start:end + 1], pos[start:end + 1], quat[start:end + 1],
                                 gimbal[start:end + 1])
            calls += 1
    with Clock() as last:
        inc.advance(t_ns[start:], pos[start:], quat[start:], gimbal[start:], final=True)
    same = (np.array_equal(inc.grid.covered, ev.grid.covered)
            and np.array_equal(inc.detect_grid.covered, ev.detect_grid.covered))
    print(f"new, during the run:            {during} in {calls} calls every {args.chunk:g} s of the run")
    print(f"new, after the last tick:       {last} (same cells as the whole-run call: {same})")

    mid = len(t_ns) // 2
    w = int(round(args.old_window * 1e9 / sc.period_ns))
    # A window of the run from the middle, re-timed from 0 (the frame times are relative to it).
    sl = slice(mid, mid + w + 1)
    tw = t_ns[sl] - t_ns[mid]
    old = new_eval(sc, plan, det)
    with Clock() as old_c:
        old.run_reference(tw, pos[sl], quat[sl], gimbal[sl])
    new_w = new_eval(sc, plan, det)
    with Clock() as new_c:
        new_w.run(tw, pos[sl], quat[sl], gimbal[sl])
    frames_w = old.grid.samples
    diff = int((old.grid.covered != new_w.grid.covered).sum())
    diff_d = int((old.detect_grid.covered != new_w.detect_grid.covered).sum())
    k = n_frames / frames_w
    print(f"old, {args.old_window:g} s window ({frames_w} frames): {old_c}; scaled to the whole run: "
          f"{old_c.wall * k:.1f} s wall, {old_c.cpu * k:.1f} s CPU ({1e6 * old_c.cpu / frames_w:.0f} us CPU a frame)")
    print(f"new, same window:               {new_c} ({1e6 * new_c.cpu / frames_w:.1f} us CPU a frame): "
          f"{old_c.cpu / max(new_c.cpu, 1e-9):.0f}x less CPU")
    print(f"cells that differ on the window: footprint {diff} of {int(old.grid.covered.sum())} covered, "
          f"detectable {diff_d} of {int(old.detect_grid.covered.sum())}")

    with tempfile.TemporaryDirectory() as tmp:
        with Clock() as png:
            ev.write_png(Path(tmp) / "coverage.png", pos, title=f"Search coverage: {sc.name}")
        print(f"coverage.png:                   {png}")
        # The other large step of the world's results after the last tick (as write_results does it).
        n = pos.shape[1]
        with Clock() as npz:
            np.savez_compressed(Path(tmp) / "trajectory.npz", t_ns=t_ns, uav_pos=pos, uav_quat=quat,
                                target_pos=np.zeros((len(t_ns), 1, 3)), gimbal_pitch=gimbal,
                                battery_soc=np.ones((len(t_ns), n)))
        print(f"trajectory.npz:                 {npz}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
