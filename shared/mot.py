"""Multi-target tracking metrics on the ground plane: CLEAR-MOT, IDF1, GOSPA and per-target figures.

Input: a sequence of :class:`MotFrame` samples, each the true positions of
the targets that count in it (``truth``: target id -> (x, y) [m, world ENU])
and the estimates (``tracks``: track id -> (x, y) [m]) of one tracker (a
UAV's confirmed tracks) or of the fleet (its fleet targets); optionally the
targets with a true detection in that frame (``detected``). Samples are
weighted equally, so fractions of samples are fractions of time only when the
samples are equally spaced (sample the fleet on a fixed clock). Pure: no
files, nothing random.

* Matching (CLEAR-MOT, Bernardin and Stiefelhagen 2008): a target and a track
  match when their distance is at most ``threshold_m``. A pair matched in the
  previous sample stays matched while it is within the threshold; the rest are
  paired by the least summed distance (Hungarian). A target's *identity
  switch* is a match to a track other than the one it was last matched to; a
  *fragmentation* is a match resumed after one or more unmatched samples
  (py-motmetrics counts the same). MOTA = 1 - (misses + false positives +
  switches) / true objects summed over samples; MOTP the mean distance of the
  matches [m] (lower is better; CLEAR-MOT's distance form).
* IDF1 (Ristani et al. 2016): targets and track ids are paired once for the
  whole sequence to maximise the samples in which a pair is matched within the
  threshold (IDTP); IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN).
* GOSPA (Rahmathullah et al. 2017, alpha = 2): per sample, with cut-off ``c``
  [m] and order ``p``: (min over assignments of the sum of d^p over pairs
  within c, plus c^p / 2 per missed target and per false track)^(1/p); its
  localisation, missed and false parts are given too; the mean over samples.
* Per target: first detection (first sample in ``detected`` or matched),
  first confirmation (first match), continuity (matched samples over the
  samples it counted in from its first confirmation on), RMSE of the matched
  estimates [m], identity switches, fragmentations and the track ids that
  held it.
* A *false track* is a track id never matched to a target in any sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from shared.assignment import solve

_NS = 1_000_000_000
XY = tuple[float, float]


@dataclass(frozen=True)
class MotFrame:
    """One sample: ``truth`` {target id: (x, y) [m]}, ``tracks`` {track id: (x, y) [m]}, at
    ``sim_time_ns``; ``detected``: targets with a true detection in it (may be empty)."""

    sim_time_ns: int
    truth: Mapping[int, XY]
    tracks: Mapping[int, XY]
    detected: frozenset[int] = field(default_factory=frozenset)


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    if cost.size == 0:
        return []
    rows, cols = solve(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols)]


def _dist(a: XY, b: XY) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def match_frames(frames: Sequence[MotFrame], threshold_m: float) -> list[dict[int, int]]:
    """Per sample {target id: track id} of the CLEAR-MOT matching (module docstring)."""
    if not threshold_m > 0:
        raise ValueError(f"threshold_m={threshold_m!r} must be positive [m]")
    prev: dict[int, int] = {}
    out = []
    for f in frames:
        cur: dict[int, int] = {}
        for g, h in prev.items():  # keep last sample's pairs still within the threshold
            if g in f.truth and h in f.tracks and _dist(f.truth[g], f.tracks[h]) <= threshold_m:
                cur[g] = h
        gs = sorted(g for g in f.truth if g not in cur)
        hs = sorted(h for h in f.tracks if h not in cur.values())
        if gs and hs:
            d = np.array([[_dist(f.truth[g], f.tracks[h]) for h in hs] for g in gs])
            cost = np.where(d <= threshold_m, d, 1e9)
            for a, b in _assign(cost):
                if d[a, b] <= threshold_m:
                    cur[gs[a]] = hs[b]
        out.append(cur)
        prev = cur
    return out


def gospa(truth: Sequence[XY], est: Sequence[XY], c: float, p: float = 2.0) -> dict[str, float]:
    """GOSPA (alpha = 2) between two sets of points [m]: ``gospa`` and its parts ``localisation``
    (sum of d^p of the assigned pairs), ``missed`` and ``false`` (c^p / 2 per missed target / false
    estimate), all in m^p except ``gospa`` [m]."""
    if not (c > 0 and p >= 1):
        raise ValueError(f"GOSPA needs c > 0 and p >= 1, got c={c!r}, p={p!r}")
    n, m = len(truth), len(est)
    loc, pairs = 0.0, 0
    if n and m:
        d = np.array([[_dist(a, b) for b in est] for a in truth])
        cost = np.minimum(d, c) ** p
        for a, b in _assign(cost):
            if d[a, b] < c:
                loc += d[a, b] ** p
                pairs += 1
    missed = (n - pairs) * c ** p / 2.0
    false = (m - pairs) * c ** p / 2.0
    return {"gospa": (loc + missed + false) ** (1.0 / p), "localisation": loc, "missed": missed, "false": false}


def _idf1(frames: Sequence[MotFrame], threshold_m: float) -> dict[str, float | None]:
    gids = sorted({g for f in frames for g in f.truth})
    hids = sorted({h for f in frames for h in f.tracks})
    n_gt = sum(len(f.truth) for f in frames)
    n_tr = sum(len(f.tracks) for f in frames)
    idtp = 0
    if gids and hids:
        gi = {g: i for i, g in enumerate(gids)}
        hi = {h: i for i, h in enumerate(hids)}
        both = np.zeros((len(gids), len(hids)))
        for f in frames:
            for g, xy in f.truth.items():
                for h, e in f.tracks.items():
                    if _dist(xy, e) <= threshold_m:
                        both[gi[g], hi[h]] += 1
        idtp = int(sum(both[a, b] for a, b in _assign(-both)))
    idfp, idfn = n_tr - idtp, n_gt - idtp
    denom = 2 * idtp + idfp + idfn
    return {"idf1": (2 * idtp / denom) if denom else None, "idtp": idtp, "idfp": idfp, "idfn": idfn}


def evaluate_mot(frames: Sequence[MotFrame], threshold_m: float, gospa_c_m: float | None = None,
                 gospa_p: float = 2.0, t0_ns: int | None = None) -> dict:
    """The module's metrics over ``frames`` (time-ordered) as a JSON-ready dict: ``mota``, ``motp_m``,
    counts (``gt``, ``matches``, ``misses``, ``false_positives``, ``id_switches``, ``fragmentations``,
    ``false_tracks``), ``idf1``, ``gospa_m`` (mean; cut-off ``gospa_c_m``, default twice the
    threshold) and ``targets``: per target id (as a string) its figures (module docstring; times
    [s] of simulated time from ``t0_ns``, the first frame's time when None; None where undefined)."""
    frames = list(frames)
    c = 2.0 * threshold_m if gospa_c_m is None else gospa_c_m
    matches = match_frames(frames, threshold_m)
    n_gt = sum(len(f.truth) for f in frames)
    n_match = sum(len(mm) for mm in matches)
    n_fp = sum(len(f.tracks) for f in frames) - n_match
    dist_sum = sum(_dist(f.truth[g], f.tracks[h]) for f, mm in zip(frames, matches) for g, h in mm.items())
    per: dict[int, dict] = {}
    last_h: dict[int, int] = {}
    was_matched: dict[int, bool] = {}
    matched_tracks = {h for mm in matches for h in mm.values()}
    for f, mm in zip(frames, matches):
        for g, xy in f.truth.items():
            r = per.setdefault(g, {"first_seen_ns": f.sim_time_ns, "first_detection_ns": None,
                                   "first_confirmation_ns": None, "samples": 0, "samples_after": 0,
                                   "matched_after": 0, "sq_err": 0.0, "id_switches": 0, "fragmentations": 0,
                                   "track_ids": []})
            r["samples"] += 1
            h = mm.get(g)
            if r["first_detection_ns"] is None and (g in f.detected or h is not None):
                r["first_detection_ns"] = f.sim_time_ns
            if h is not None and r["first_confirmation_ns"] is None:
                r["first_confirmation_ns"] = f.sim_time_ns
            if r["first_confirmation_ns"] is not None:
                r["samples_after"] += 1
                r["matched_after"] += int(h is not None)
            if h is not None:
                r["sq_err"] += _dist(xy, f.tracks[h]) ** 2
                if g in last_h and last_h[g] != h:
                    r["id_switches"] += 1
                if g in was_matched and not was_matched[g]:
                    r["fragmentations"] += 1
                if h not in r["track_ids"]:
                    r["track_ids"].append(h)
                last_h[g] = h
                was_matched[g] = True
            elif g in was_matched:
                was_matched[g] = False
    t0 = t0_ns if t0_ns is not None else (frames[0].sim_time_ns if frames else 0)
    targets = {}
    for g in sorted(per):
        r = per[g]
        n_m = sum(1 for mm in matches if g in mm)

        def rel(t):
            return None if t is None else (t - t0) / _NS
        targets[str(g)] = {
            "first_seen_s": rel(r["first_seen_ns"]), "first_detection_s": rel(r["first_detection_ns"]),
            "first_confirmation_s": rel(r["first_confirmation_ns"]),
            "continuity": (r["matched_after"] / r["samples_after"]) if r["samples_after"] else None,
            "rmse_m": math.sqrt(r["sq_err"] / n_m) if n_m else None, "samples": r["samples"],
            "matched": n_m, "id_switches": r["id_switches"], "fragmentations": r["fragmentations"],
            "track_ids": r["track_ids"]}
    id_sw = sum(r["id_switches"] for r in per.values())
    all_tracks = {h for f in frames for h in f.tracks}
    g_all = [gospa(list(f.truth.values()), list(f.tracks.values()), c, gospa_p) for f in frames]
    res = {
        "threshold_m": threshold_m, "samples": len(frames), "gt": n_gt, "matches": n_match,
        "misses": n_gt - n_match, "false_positives": n_fp, "id_switches": id_sw,
        "fragmentations": sum(r["fragmentations"] for r in per.values()),
        "mota": (1.0 - (n_gt - n_match + n_fp + id_sw) / n_gt) if n_gt else None,
        "motp_m": (dist_sum / n_match) if n_match else None,
        "false_tracks": sorted(all_tracks - matched_tracks),
        "gospa_c_m": c, "gospa_p": gospa_p,
        "gospa_m": float(np.mean([x["gospa"] for x in g_all])) if g_all else None,
        "targets": targets,
    }
    res.update(_idf1(frames, threshold_m))
    return res


def write_timeline(frames: Sequence[MotFrame], threshold_m: float, path, title: str = "Targets over time",
                   subtitle: str = "") -> None:
    """A timeline per target (one row each) to ``path`` (PNG): grey where the target counted, coloured
    by the track id that held it where matched, a triangle at its first detection and a diamond at its
    first confirmation; time [s] from the first sample."""
    from shared import plotting

    frames = list(frames)
    if not frames:
        raise ValueError("no samples to draw")
    matches = match_frames(frames, threshold_m)
    gids = sorted({g for f in frames for g in f.truth})
    res = evaluate_mot(frames, threshold_m)
    t0 = frames[0].sim_time_ns
    ts = np.array([(f.sim_time_ns - t0) / _NS for f in frames])
    dt = float(np.median(np.diff(ts))) if len(ts) > 1 else 1.0
    fig, ax = plotting.new_figure(8.0, 1.0 + 0.45 * max(1, len(gids)))
    hids = sorted({h for mm in matches for h in mm.values()})
    colour = {h: plotting.UAV_COLORS[i % len(plotting.UAV_COLORS)] for i, h in enumerate(hids)}
    for row, g in enumerate(gids):
        present = [t for t, f in zip(ts, frames) if g in f.truth]
        ax.broken_barh(_runs(present, dt), (row - 0.35, 0.7), facecolors="#e6e6e6")
        for h in hids:
            held = [t for t, f, mm in zip(ts, frames, matches) if mm.get(g) == h]
            if held:
                ax.broken_barh(_runs(held, dt), (row - 0.3, 0.6), facecolors=colour[h], label=f"track {h}")
        r = res["targets"][str(g)]
        if r["first_detection_s"] is not None:
            ax.plot([r["first_detection_s"]], [row + 0.42], marker="v", color="black", markersize=5)
        if r["first_confirmation_s"] is not None:
            ax.plot([r["first_confirmation_s"]], [row + 0.42], marker="D", color="black", markersize=4)
    ax.set_yticks(range(len(gids)))
    ax.set_yticklabels([f"target {g}" for g in gids])
    ax.set_ylim(-0.7, len(gids) - 0.3)
    ax.set_xlabel("time [s]")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    if uniq:
        ax.legend(list(uniq.values()), list(uniq.keys()), fontsize=plotting.FONT_SIZE - 1, loc="upper left",
                  bbox_to_anchor=(1.0, 1.0), frameon=False)
    plotting.title(ax, title, subtitle or f"match within {threshold_m:g} m; v first detection, "
                                          f"\u25c6 first confirmation")
    plotting.save(fig, path)


def _runs(times: Sequence[float], dt: float) -> list[tuple[float, float]]:
    """(start, width) bars of consecutive samples ``dt`` apart (a gap of over 1.5 dt splits a bar)."""
    out: list[tuple[float, float]] = []
    for t in times:
        if out and t - (out[-1][0] + out[-1][1]) <= 0.5 * dt + 1e-9:
            out[-1] = (out[-1][0], t + dt - out[-1][0])
        else:
            out.append((t, dt))
    return out
