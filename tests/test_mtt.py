"""Multi-target tracking core (services/tracker/mtt.py): the assignment, the roles, identity kept
through crossings and side-by-side walks, clutter, kinds; and the single-target case unchanged."""

from __future__ import annotations

import numpy as np
import pytest

FPS = 30
DT_NS = 1_000_000_000 // FPS
MEAS_STD_M = 0.3


def meas(xy, rng=None, std=MEAS_STD_M):
    from services.tracker.estimator import Measurement

    p = np.asarray(xy, dtype=float)
    if rng is not None:
        p = p + rng.normal(0.0, std, 2)
    return Measurement(p, std ** 2 * np.eye(2))


def run(truth_fn, n_frames, rng, p_detect=0.95, merge_m=0.0, clutter=0, clutter_box=20.0, kinds=None):
    """Drive a MultiTargetTracker with noisy measurements of the targets ``truth_fn(k) -> (n, 2)``;
    targets closer than ``merge_m`` give one detection at their midpoint (one box for two people).
    Returns per frame (truth (n, 2), {track id: (x, y)})."""
    from services.tracker.mtt import MultiTargetTracker

    tr = MultiTargetTracker()
    log = []
    for k in range(n_frames):
        truth = np.asarray(truth_fn(k), dtype=float)
        pts = [p for p in truth]
        if merge_m > 0 and len(pts) == 2 and np.hypot(*(pts[0] - pts[1])) < merge_m:
            pts = [(pts[0] + pts[1]) / 2.0]
        ms, ks = [], []
        for j, p in enumerate(pts):
            if rng.random() < p_detect:
                ms.append(meas(p, rng))
                ks.append(kinds[j] if kinds and len(pts) == len(truth) else None)
        for _ in range(clutter):
            ms.append(meas(rng.uniform(-clutter_box, clutter_box, 2)))
            ks.append(None)
        out = tr.step_measurements(k * DT_NS, ms, ks)
        log.append((truth, {t.track_id: np.array(t.position_enu[:2]) for t in out.tracks}))
    return tr, log


def identities(log, radius_m=1.5, after=0):
    """For each target, the sequence of track ids that were nearest to it within ``radius_m`` (frames
    from ``after`` on; None where none was)."""
    n = len(log[0][0])
    ids = [[] for _ in range(n)]
    for truth, tracks in log[after:]:
        for j in range(n):
            best = min(tracks.items(), key=lambda kv: np.hypot(*(kv[1] - truth[j])), default=None)
            ok = best is not None and np.hypot(*(best[1] - truth[j])) <= radius_m
            ids[j].append(best[0] if ok else None)
    return ids


def switches(seq):
    ids = [i for i in seq if i is not None]
    return sum(1 for a, b in zip(ids, ids[1:]) if a != b)


def mot(log, threshold_m=1.5, after=0):
    """CLEAR-MOT figures (shared/mot.py) of a run's log."""
    from shared.mot import MotFrame, evaluate_mot

    frames = [MotFrame(k * DT_NS, {j + 1: tuple(p) for j, p in enumerate(truth)},
                       {h: tuple(xy) for h, xy in tracks.items()}) for k, (truth, tracks) in enumerate(log)][after:]
    return evaluate_mot(frames, threshold_m)


# ----------------------------------------------------------------------------- assignment
@pytest.mark.parametrize("shape", [(1, 1), (3, 3), (2, 5), (5, 2), (6, 6), (4, 7)])
def test_hungarian_matches_scipy(shape):
    from scipy.optimize import linear_sum_assignment

    from services.tracker.mtt import hungarian

    rng = np.random.default_rng(sum(shape))
    for _ in range(20):
        c = rng.uniform(0, 10, shape)
        r1, c1 = hungarian(c)
        r2, c2 = linear_sum_assignment(c)
        assert len(r1) == min(shape)
        assert c[r1, c1].sum() == pytest.approx(c[r2, c2].sum())
        assert len(set(c1.tolist())) == len(c1)


def test_gnn_is_global_not_greedy_and_gated():
    """Greedy would give track 0 the measurement 0.45 m from it and leave track 1 with nothing in its gate;
    the joint optimum gives each track its own one; a measurement outside every gate goes to none."""
    from services.tracker.estimator import EstimatorConfig
    from services.tracker.mtt import GnnAssociator, MTrack

    cfg = EstimatorConfig()
    tracks = [MTrack(1, meas((0.0, 0.0)), 0, cfg), MTrack(2, meas((1.0, 0.0)), 0, cfg)]
    ms = [meas((0.45, 0.0)), meas((-0.6, 0.0)), meas((30.0, 0.0))]
    gnn = GnnAssociator(cfg.gate_d2)
    d2 = gnn.distances(tracks, ms)
    assert d2[0, 0] < d2[0, 1] and d2[1, 1] > cfg.gate_d2  # greedy: track 0 takes 0, track 1 has none
    assert gnn.associate(tracks, ms) == {0: 1, 1: 0}
    assert gnn.associate(tracks, [ms[2]]) == {}
    # kinds: a vehicle measurement never updates a pedestrian track
    tracks[0].kind = "pedestrian"
    assert gnn.associate(tracks[:1], [meas((0.1, 0.0))], ["vehicle"]) == {}
    assert gnn.associate(tracks[:1], [meas((0.1, 0.0))], ["pedestrian"]) == {0: 0}


# ----------------------------------------------------------------------------- identity
def crossing(k, between_deg=90.0, speed=1.4, t_cross_s=8.0):
    """Two walkers on straight lines through the origin, ``between_deg`` between their headings (180:
    head-on, small: converging side by side), both at the origin at ``t_cross_s``."""
    t = k / FPS - t_cross_s
    out = []
    for a in (90.0 - between_deg / 2.0, 90.0 + between_deg / 2.0):
        r = np.radians(a)
        out.append(speed * t * np.array([np.cos(r), np.sin(r)]))
    return np.array(out)


@pytest.mark.parametrize("between_deg,merge_m,max_swapped", [(90.0, 0.0, 1), (90.0, 0.6, 1), (135.0, 0.6, 1),
                                                             (170.0, 0.6, 1), (45.0, 0.6, 2), (30.0, 0.6, 2)])
def test_two_walkers_crossing_keep_their_identities(between_deg, merge_m, max_swapped):
    """Two walkers cross, both at the crossing at once (within ``merge_m`` of each other they give one
    detection between them), 0.3 m measurement noise, 5 % missed detections. Over 8 seeds no crossing
    makes a false or a third track and each walker is held through it; at most ``max_swapped`` swap the
    two identities: when both stand on one spot it is a coin toss, the more so the longer they walk
    close together (45 degrees apart they give one detection for 1.1 s, 30 degrees apart for 1.6 s:
    with positions alone, two walkers merging at a shallow angle cannot be told apart)."""
    swapped = 0
    for seed in range(8):
        rng = np.random.default_rng(1000 * int(between_deg) + seed)
        tr, log = run(lambda k: crossing(k, between_deg), 16 * FPS, rng, merge_m=merge_m)
        res = mot(log, after=2 * FPS)
        assert res["false_tracks"] == [], (seed, res)
        assert res["id_switches"] in (0, 2), (seed, res)  # a swap is one switch per walker
        swapped += res["id_switches"] > 0
        for g in ("1", "2"):
            assert len(res["targets"][g]["track_ids"]) <= 2
            assert res["targets"][g]["continuity"] >= 0.95, (seed, res["targets"])
            assert res["targets"][g]["fragmentations"] <= 1
        if not res["id_switches"]:
            assert res["targets"]["1"]["track_ids"] != res["targets"]["2"]["track_ids"]
    assert swapped <= max_swapped


def test_two_walkers_side_by_side_stay_two_tracks():
    """Two walkers 1.5 m apart walking side by side for 30 s, then one turns away: two tracks
    throughout, each on its own walker."""
    rng = np.random.default_rng(7)

    def truth(k):
        t = k / FPS
        a = np.array([0.0, 1.4 * t])
        b = a + (1.5, 0.0) + (max(0.0, t - 30.0) * 1.0, 0.0)
        return np.array([a, b])

    tr, log = run(truth, 40 * FPS, rng, p_detect=0.9)
    ids = identities(log, radius_m=1.0, after=FPS)
    assert [switches(s) for s in ids] == [0, 0]
    assert ids[0][-1] != ids[1][-1]
    for seq in ids:
        assert sum(i is not None for i in seq) >= 0.97 * len(seq)
    assert len(tr.confirmed_tracks) == 2


def test_clutter_never_confirms_and_does_not_steal_tracks():
    """Three walkers among two false measurements per frame spread over 40 x 40 m: three confirmed
    tracks, each on its walker, no other confirmed track ever."""
    rng = np.random.default_rng(11)
    starts = np.array([(-10.0, -10.0), (0.0, 5.0), (10.0, -5.0)])
    vels = np.array([(1.0, 0.5), (-0.8, 0.9), (0.2, 1.3)])
    tr, log = run(lambda k: starts + vels * k / FPS, 20 * FPS, rng, p_detect=0.9, clutter=2)
    for truth, tracks in log:
        assert len(tracks) <= 3
    ids = identities(log, after=FPS)
    assert [switches(s) for s in ids] == [0, 0, 0]
    assert len({s[-1] for s in ids}) == 3


def test_a_walker_gone_for_3s_is_reacquired_under_its_id():
    """One of two walkers is hidden for 3 s (under a tree): its track coasts and takes it back under the
    same id on M hits; the other walker's track is unaffected."""
    from services.tracker.mtt import MultiTargetTracker

    rng = np.random.default_rng(5)
    tr = MultiTargetTracker()
    hidden = range(5 * FPS, 8 * FPS)
    ids_a, ids_b = set(), set()
    for k in range(12 * FPS):
        t = k / FPS
        a, b = np.array([0.0, 1.4 * t]), np.array([8.0, 1.2 * t])
        ms = ([] if k in hidden else [meas(a, rng)]) + [meas(b, rng)]
        out = tr.step_measurements(k * DT_NS, ms)
        if k >= FPS and k not in hidden and k >= hidden.stop + 10 or FPS <= k < hidden.start:
            near = {te.track_id: np.hypot(*(np.array(te.position_enu[:2]) - a)) for te in out.tracks}
            ids_a.add(min(near, key=near.get))
            near = {te.track_id: np.hypot(*(np.array(te.position_enu[:2]) - b)) for te in out.tracks}
            ids_b.add(min(near, key=near.get))
    assert len(ids_a) == 1 and len(ids_b) == 1 and ids_a != ids_b


def test_one_walker_confirms_in_the_same_frame_as_the_single_target_tracker():
    from services.tracker.estimator import EstimatorConfig, TargetTracker
    from services.tracker.mtt import MultiTargetConfig, MultiTargetTracker, as_single

    rng = np.random.default_rng(3)
    single = TargetTracker()
    multi = MultiTargetTracker(MultiTargetConfig(EstimatorConfig(), accel_by_kind=()))  # the same filter
    for k in range(5 * FPS):
        m = [meas((0.5 * k / FPS, 1.4 * k / FPS), rng)] if k % 7 else []
        a = single.step_measurements(k * DT_NS, m)
        b = as_single(multi.step_measurements(k * DT_NS, m), 1)
        assert a.status == b.status, k
        if a.confirmed:
            assert a.track_id == b.track_id == 1
            assert np.allclose(a.position_enu, b.position_enu) and np.allclose(a.position_cov_m2, b.position_cov_m2)


def test_tracks_of_a_vehicle_and_a_walker_keep_their_kind():
    """A car passes 1 m from a standing walker: each measurement of a kind updates only its track."""
    rng = np.random.default_rng(9)

    def truth(k):
        t = k / FPS
        return np.array([(0.0, 0.0), (-40.0 + 8.0 * t, 1.0)])

    tr, log = run(truth, 10 * FPS, rng, kinds=["pedestrian", "vehicle"])
    ids = identities(log, radius_m=2.0, after=FPS)
    assert [switches(s) for s in ids] == [0, 0]
    kinds = {t.track_id: t.kind for t in tr.confirmed_tracks}
    assert kinds[ids[0][-1]] == "pedestrian" and kinds[ids[1][-1]] == "vehicle"


def test_bad_input_is_named():
    from services.tracker.mtt import MultiTargetConfig, MultiTargetTracker

    tr = MultiTargetTracker()
    tr.step_measurements(DT_NS, [])
    with pytest.raises(ValueError, match="back in time"):
        tr.step_measurements(0, [])
    with pytest.raises(TypeError, match="integer"):
        tr.step_measurements(1.5e9, [])
    with pytest.raises(ValueError, match="kinds"):
        tr.step_measurements(2 * DT_NS, [meas((0, 0))], ["pedestrian", "vehicle"])
    with pytest.raises(ValueError, match="max_confirmed"):
        MultiTargetConfig(max_confirmed=0)
