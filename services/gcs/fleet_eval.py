"""Fleet-wide multi-target figures of a finished run: the GCS's fleet targets against the true targets.

``python -m services.gcs.fleet_eval RUN_DIR`` reads ``RUN_DIR/gcs.json`` (its
``fleet_targets.log``: once a second each fleet target's estimate, holders and
assigned UAV) and ``RUN_DIR/trajectory.npz`` (the world's true target
positions per tick), and writes ``RUN_DIR/fleet_mot.json``
(:func:`shared.mot.evaluate_mot` of the fleet: every target counts in
every sample; a fleet target is an estimate in a sample while some UAV holds
it) and ``RUN_DIR/targets_timeline.png`` (one row per true target, coloured by
the fleet target that held it). The match distance is the scenario's
``tracking.mot_match_m`` (``--match-m`` overrides it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from shared.mot import MotFrame, evaluate_mot, write_timeline

_NS = 1_000_000_000


def fleet_frames(log: list[dict], t_ns: np.ndarray, target_pos: np.ndarray) -> list[MotFrame]:
    """One :class:`MotFrame` per fleet log entry: the true targets (ids from 1) at the last tick at or
    before the entry's time, and the fleet targets held then."""
    frames = []
    t_ns = np.asarray(t_ns, dtype=np.int64)
    pos = np.asarray(target_pos, dtype=float).reshape(len(t_ns), -1, 3)
    for e in log:
        t = int(round(e["t_s"] * _NS))
        i = int(np.searchsorted(t_ns, t, side="right")) - 1
        if i < 0:
            continue
        truth = {j + 1: (float(pos[i, j, 0]), float(pos[i, j, 1])) for j in range(pos.shape[1])}
        tracks = {int(k): (float(v[0]), float(v[1])) for k, v in e["targets"].items() if v[2]}
        frames.append(MotFrame(t, truth, tracks))
    return frames


def evaluate_run(run_dir: Path, match_m: float | None = None) -> dict:
    """The fleet's figures of ``run_dir`` (module docstring); writes fleet_mot.json and the timeline."""
    gcs = json.loads((run_dir / "gcs.json").read_text())
    ft = gcs.get("fleet_targets") or {}
    traj = np.load(run_dir / "trajectory.npz")
    if match_m is None:
        from shared.scenario import load_scenario

        sc_path = next(iter(sorted(run_dir.glob("scenario*.yaml"))), None)
        match_m = load_scenario(sc_path).tracking.mot_match_m if sc_path is not None else 3.0
    frames = fleet_frames(ft.get("log", []), traj["t_ns"], traj["target_pos"])
    res = evaluate_mot(frames, match_m, t0_ns=0) if frames else {"samples": 0}  # times: of the run
    res["found"] = ft.get("found")
    res["expected"] = ft.get("expected")
    res["all_found_s"] = ft.get("all_found_s")
    (run_dir / "fleet_mot.json").write_text(json.dumps(res, indent=2, default=float))
    if frames:
        write_timeline(frames, match_m, run_dir / "targets_timeline.png", title="Fleet targets over time",
                       subtitle=f"colour: the fleet target held within {match_m:g} m of it")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--match-m", type=float, default=None)
    a = ap.parse_args(argv)
    res = evaluate_run(a.run_dir, a.match_m)
    print(json.dumps({k: v for k, v in res.items() if k != "targets"}, default=float))
    for g, r in (res.get("targets") or {}).items():
        print(f"target {g}: {json.dumps(r, default=float)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
