"""report.html: one page per run, from the files of its results folder, that a browser opens alone.

The folder here is written by the test with the project's own code where it draws (coverage.png
from a recorded search_small trajectory, the cooperation timeline, the tracking plots) and
metrics in the shape the services write them; the page is then loaded in headless Chromium
(Debian's ``chromium``, installed by ``make install-test``) and its screenshot checked. The whole
runs check that ``mtst run`` writes the report (tests/test_search_run.py).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).with_name("data") / "search_small_trajectory.npz"
SECTIONS = ("summary", "results", "plots", "timeline", "files", "metrics")


def _results_folder(out: Path) -> Path:
    """A results folder as a cooperative search run leaves it (smaller)."""
    from services.gcs.search import plan_search
    from services.launcher.launcher import split_tracking
    from services.tracker.metrics import PRECISION_THRESHOLDS_PX, SUCCESS_THRESHOLDS, write_plots
    from services.launcher.coop_eval import write_timeline
    from services.world.search_eval import SearchEvaluation, detectable_footprint
    from shared.scenario import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(ROOT / "scenarios" / "search_small.yaml")
    plan = plan_search(sc)
    d = np.load(DATA)
    t, pos = d["t_ns"].astype(np.int64), d["uav_pos"].astype(float)
    ev = SearchEvaluation(plan, sc.search.cell_m, detectable_footprint(sc, plan.camera))
    ev.run(t, pos, d["uav_quat"].astype(float), d["gimbal_pitch"].astype(float))
    coverage = ev.metrics(t, pos)
    ev.write_png(out / "coverage.png", pos, title="Search coverage: search_small (seed 3)")
    end_s = float(t[-1]) / 1e9
    write_timeline({1: [(0.0, 20.0, "search"), (20.0, end_s, "track")], 2: [(0.0, 25.0, "search"),
                                                                             (25.0, end_s, "assist")]},
                   {1: [(21.0, 40.0)], 2: [(27.0, 44.0)]},
                   [{"purpose": "assist", "opened_s": 22.0, "requester": 1, "closed_s": 28.0,
                     "outcome": "reacquired"}], out / "timeline.png", end_s)
    prec = np.clip(np.asarray(PRECISION_THRESHOLDS_PX) / 25.0, 0, 0.9)
    succ = np.clip(1.0 - np.asarray(SUCCESS_THRESHOLDS), 0, 1) * 0.8
    curves = {"estimated_vs_gt": {"precision_curve": list(prec), "precision_at_20px": 0.8,
                                  "success_curve": list(succ), "success_auc": 0.41}}
    write_plots({"curves": curves}, out)
    per_uav = {"1": {"detector_recall": 0.62, "false_positives_per_frame": 0.01, "n_frames": 300,
                     "time_to_first_detection_s": 19.5, "world_rmse_m": 0.8, "continuity": 0.9,
                     "time_to_first_confirmation_s": 20.1, "curves": curves}}
    detection, tracking = split_tracking(per_uav)
    met = {
        "scenario": "search_small", "scenario_path": "scenarios/search_small.yaml", "seed": 3,
        "run_id": "search_small-3-test", "uavs": 2, "end_reason": "completed",
        "end_detail": "the GCS reports every UAV swept its sub-area <b>escaped</b>",
        "sim_time_s": end_s, "wall_time_s": 20.0, "rtf": end_s / 20.0,
        "barrier": {"ticks": len(t), "sync_period_ms": 20, "tick_wall_ms_p50": 2.5, "tick_wall_ms_p99": 9.0,
                    "participants": ["gcs", "uav1", "uav2"]},
        "lost": {}, "malformed_messages": {}, "state_digest": "ab" * 32, "versions": {"python": "3"},
        "battery_swaps": [{"uav_id": 2, "sim_time_s": 30.0, "soc_before": 0.3}],
        "energy_drawn_wh": {"1": 1.9, "2": 1.8},
        "network": {"backend": "netem", "links": {"uav1->gcs": {"sent": 100, "delivered": 97},
                                                 "gcs->uav1": {"sent": 4, "delivered": 4}}},
        "flight": {"per_uav": {}}, "coverage": coverage, "detection": detection, "tracking": tracking,
        "coop": {"fleet_in_view_fraction": 0.7, "fleet_first_in_view_s": 21.0, "yields": 0,
                 "assist": {"sent": 1, "answered": 1, "successful": 1, "expired": 0},
                 "handover": {"attempted": 0, "succeeded": 0, "gaps_s": [], "list": []},
                 "time_in_role_s": {"1": {"search": 20.0, "track": 26.3}, "2": {"search": 25.0, "assist": 21.3}},
                 "in_view_s_by_uav": {"1": 19.0, "2": 17.0}},
        "exit_codes": {"router": 0, "world": 0, "gcs": 0, "agents-1_2": 0},
    }
    (out / "metrics.json").write_text(json.dumps(met, indent=2))
    status = []
    for uid in (1, 2):
        for t_s, mode, armed, phase in ((0.0, "STABILIZE", False, "idle"), (1.6, "GUIDED", False, "idle"),
                                        (2.1, "GUIDED", True, "idle"), (3.1, "AUTO", True, "idle"),
                                        (40.0, "RTL", True, "idle")):
            status.append({"uav_id": uid, "sim_time_ns": int(t_s * 1e9), "mode": mode, "armed": armed,
                           "mission_phase": phase, "detail": ""})
    (out / "status_log.json").write_text(json.dumps(status))
    (out / "coop_log.json").write_text(json.dumps([
        {"t_s": 22.0, "uav_id": 1, "event": "request_opened", "role": "track", "request_id": 1, "purpose": "assist"},
        {"t_s": 22.5, "uav_id": 2, "event": "offer_sent", "role": "search", "request_id": 1},
        {"t_s": 25.0, "uav_id": 2, "event": "role", "role": "assist"}]))
    (out / "run.rrd").write_bytes(b"\0" * 2048)
    (out / "logs").mkdir(exist_ok=True)
    (out / "logs" / "world.log").write_text("world log\n")
    return out


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    return _results_folder(tmp_path_factory.mktemp("report") / "run")


def test_report_has_every_section_the_plots_and_the_links(results, tmp_path):
    from services.launcher.report import write_report

    out = Path(shutil.copytree(results, tmp_path / "run"))
    path = write_report(out)
    assert path == out / "report.html"
    page = path.read_text()
    for sec in SECTIONS:
        assert f"id='{sec}'" in page, sec
    # Every plot embedded (the page stands alone), each also linked.
    for png in ("coverage.png", "timeline.png", "precision.png", "success.png"):
        assert f"alt='{png}' src='data:image/png;base64," in page and f"href='{png}'" in page, png
    assert page.count("data:image/png;base64,") == 4
    assert "href='run.rrd'" in page and "rerun run.rrd" in page and "href='logs/world.log'" in page
    # Headline figures, the timeline's events, escaped text, nothing fetched or run.
    assert "100.00 %" in page and "96.55 %" in page  # seen, and where a target was detectable
    assert "request_opened" in page and "battery swapped" in page and "mode AUTO" in page
    assert "&lt;b&gt;escaped&lt;/b&gt;" in page and "<b>escaped" not in page
    assert "<script" not in page and "src='http" not in page and "href='http" not in page
    # Files that are not there leave their parts out; an unreadable metrics.json says so.
    for f in ("coop_log.json", "status_log.json", "timeline.png"):
        (out / f).unlink()
    page = write_report(out).read_text()
    assert "request_opened" not in page and page.count("data:image/png;base64,") == 3
    (out / "metrics.json").write_text("{not json")
    page = write_report(out).read_text()
    assert "metrics.json" in page and "unreadable" in page


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None, reason="Debian's chromium is not installed (apt-get install chromium; "
                                                 "make install-test installs it)")
def test_report_renders_in_headless_chromium(results, tmp_path):
    import cv2

    from services.launcher.report import write_report

    page = write_report(results)
    shot = tmp_path / "report.png"
    r = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                        "--window-size=1280,2000", "--hide-scrollbars", page.resolve().as_uri()],
                       capture_output=True, text=True, timeout=180)
    assert shot.exists(), r.stdout + r.stderr
    assert shot.stat().st_size > 50_000  # a page with tables and pictures, not a blank one
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (2000, 1280)
    assert img.std() > 20
    colours = np.unique(img.reshape(-1, 3)[::7], axis=0)
    assert len(colours) > 200, len(colours)  # text, tables and the embedded plots
    # The header band (grey) above a white page (its right margin, past the content), and the
    # coverage map's greens further down.
    assert abs(int(img[15, 640].mean()) - 246) <= 4 and img[300:, 1250:].min() >= 250
    green = (img[:, :, 1] > img[:, :, 2] + 40) & (img[:, :, 1] > img[:, :, 0] + 40)
    assert green.sum() > 20_000
