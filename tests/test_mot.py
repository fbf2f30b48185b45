"""Multi-target metrics (shared/mot.py): CLEAR-MOT, IDF1, GOSPA and per-target figures on
hand-made sequences whose values are worked out by hand."""

from __future__ import annotations

import math

import pytest

NS = 1_000_000_000


def frames(rows):
    """rows: (t [s], truth {id: xy}, tracks {id: xy}[, detected ids])."""
    from shared.mot import MotFrame

    return [MotFrame(int(r[0] * NS), r[1], r[2], frozenset(r[3]) if len(r) > 3 else frozenset()) for r in rows]


def test_perfect_tracking():
    from shared.mot import evaluate_mot

    fs = frames([(t, {1: (t, 0.0), 2: (0.0, t)}, {7: (t + 0.3, 0.0), 9: (0.0, t - 0.4)}) for t in range(1, 11)])
    r = evaluate_mot(fs, 1.0)
    assert r["mota"] == 1.0 and r["idf1"] == 1.0
    assert r["motp_m"] == pytest.approx(0.35)
    assert r["id_switches"] == r["fragmentations"] == r["false_positives"] == r["misses"] == 0
    assert r["targets"]["1"]["rmse_m"] == pytest.approx(0.3) and r["targets"]["2"]["rmse_m"] == pytest.approx(0.4)
    assert r["targets"]["1"]["continuity"] == 1.0 and r["targets"]["1"]["track_ids"] == [7]
    assert r["false_tracks"] == []
    assert r["gospa_m"] == pytest.approx(math.sqrt(0.3 ** 2 + 0.4 ** 2))


def test_swap_miss_false_track_and_fragmentation_are_counted():
    """Target 1: held by track 5 at 0-1 s, missed at 2 s (a fragmentation when it resumes), then held by
    track 6 (an identity switch); a false track 8 far from both at 3 s; target 2 never held."""
    from shared.mot import evaluate_mot

    fs = frames([
        (0, {1: (0, 0), 2: (50, 50)}, {5: (0, 0)}, {1}),
        (1, {1: (1, 0), 2: (50, 50)}, {5: (1, 0)}),
        (2, {1: (2, 0), 2: (50, 50)}, {}),
        (3, {1: (3, 0), 2: (50, 50)}, {6: (3, 0), 8: (20, 20)}),
        (4, {1: (4, 0), 2: (50, 50)}, {6: (4, 0)}, {2}),
    ])
    r = evaluate_mot(fs, 1.0)
    assert (r["gt"], r["matches"], r["misses"], r["false_positives"], r["id_switches"]) == (10, 4, 6, 1, 1)
    assert r["mota"] == pytest.approx(1 - (6 + 1 + 1) / 10)
    assert r["fragmentations"] == 1
    t1, t2 = r["targets"]["1"], r["targets"]["2"]
    assert t1["track_ids"] == [5, 6] and t1["id_switches"] == 1 and t1["fragmentations"] == 1
    assert t1["first_detection_s"] == 0 and t1["first_confirmation_s"] == 0 and t1["continuity"] == 0.8
    assert t2["first_detection_s"] == 4 and t2["first_confirmation_s"] is None and t2["continuity"] is None
    assert r["false_tracks"] == [8]
    # IDF1: best one-to-one pairing gives target 1 one of its tracks (2 frames): 2*2 / (2*2 + 3 + 8)
    assert (r["idtp"], r["idfp"], r["idfn"]) == (2, 3, 8)
    assert r["idf1"] == pytest.approx(4 / 15)


def test_clear_mot_keeps_a_match_through_a_crossing():
    """Two targets cross; tracks stay on their targets; at the crossing track 2 is nearer target 1 but
    the previous match is kept while within the threshold: no switch."""
    from shared.mot import evaluate_mot

    fs = frames([(0, {1: (-1, 0), 2: (1, 0)}, {1: (-1, 0), 2: (1, 0)}),
                 (1, {1: (0, 0), 2: (0.1, 0)}, {1: (0.3, 0), 2: (0.0, 0)}),
                 (2, {1: (1, 0), 2: (-1, 0)}, {1: (1, 0), 2: (-1, 0)})])
    r = evaluate_mot(fs, 1.0)
    assert r["id_switches"] == 0 and r["matches"] == 6


def test_gospa_parts():
    from shared.mot import gospa

    g = gospa([(0, 0), (10, 0)], [(0, 1), (30, 30), (40, 40)], c=5.0, p=2)
    assert g["localisation"] == pytest.approx(1.0)
    assert g["missed"] == pytest.approx(12.5) and g["false"] == pytest.approx(25.0)
    assert g["gospa"] == pytest.approx(math.sqrt(1 + 12.5 + 25))
    assert gospa([], [], 5.0)["gospa"] == 0.0
    with pytest.raises(ValueError, match="c > 0"):
        gospa([], [], 0.0)


def test_timeline_plot(tmp_path):
    from shared.mot import write_timeline

    fs = frames([(t, {1: (t, 0), 2: (0, t)}, ({3: (t, 0)} if t < 5 else {4: (t, 0)}) | ({5: (0, t)} if t > 2 else {}))
                 for t in range(10)])
    p = tmp_path / "timeline.png"
    write_timeline(fs, 1.0, p, subtitle="test")
    assert p.stat().st_size > 5000
    with pytest.raises(ValueError, match="no samples"):
        write_timeline([], 1.0, p)
