"""Watching a run in Rerun: the layout (blueprint) every recording carries, the live stream's
reduced camera frames, the launcher's merge into one run.rrd, and the web viewer showing the
views of a recording in headless Chromium (Debian's ``chromium`` with SwiftShader; the driver is
tests/webviewer.py).

The recording here is written with the services' own sink (shared/viz.py) and the search
evaluation from a recorded search_small trajectory, as the world and a tracker write theirs; the
whole runs check that a real run's run.rrd holds these entities (tests/test_search_run.py,
tests/test_tracking_run.py).
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.webviewer import RERUN, Chromium, chromium, free_port, serve_rrd, stop_group

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).with_name("data") / "search_small_trajectory.npz"
CAMERA_BGR = (200, 40, 200)  # the synthetic camera image's colour (magenta), BGR


def _camera_image(k: int) -> np.ndarray:
    img = np.zeros((480, 640, 3), np.uint8)
    img[:] = CAMERA_BGR
    img[200:280, 100 + 4 * k:180 + 4 * k] = (20, 20, 20)  # a dark figure that moves
    return img


def write_recording(save: Path | None, run_id: str = "view-test", mode: str = "none", url: str | None = None,
                    frames: int = 12):
    """A search-and-track recording as the world, one tracker and the GCS write it: blueprint,
    plan, coverage growing, UAV poses, paths, battery, RTF, a camera with its boxes, a coop event,
    an open sweep on the map."""
    from services.gcs.search import plan_search
    from services.world.search_eval import SearchEvaluation
    from shared.scenario import load_scenario
    from shared.viz import ViewSpec, Viz, blueprint

    sc = load_scenario(ROOT / "scenarios" / "search_small.yaml")
    plan = plan_search(sc)
    d = np.load(DATA)
    t, pos, quat, gim = (d["t_ns"].astype(np.int64), d["uav_pos"].astype(float), d["uav_quat"].astype(float),
                         d["gimbal_pitch"].astype(float))
    # Time runs 4 times faster than flown (fewer camera frames, the same paths): a viewer that
    # plays a file from its start at 1x reaches the end in seconds.
    t = t // 4
    ev = SearchEvaluation(plan, sc.search.cell_m, snapshot_every_s=2.0)
    v = Viz(run_id, mode, url, save, live_camera_every=2, live_camera_scale=0.5)
    v.ground(150.0)
    for i in (1, 2):
        v.uav_body(i, 0.25)
    v.target_body(1)
    v.series_styles(2, [1])
    v.send_blueprint(blueprint(ViewSpec(bounds=plan.region.bounds, n_uavs=2, search_map=True, cameras=[1],
                                        coop=True, replans=True)))
    v.search_plan([np.asarray(x.subarea.exterior.coords) for x in plan.tasks],
                  [np.asarray(x.plan.waypoints) for x in plan.tasks], plan.altitude_m, ev.map_px)
    v.map_uav_styles(2)
    o, e = ev.map_px(np.array([[0.0, 0.0], [1.0, 1.0]]))
    v.map_frame(o, e - o)
    half = len(t) // 2  # the recording stops halfway: coverage still growing
    step = 20
    ev.advance(t[:half], pos[:half], quat[:half], gim[:half])
    ev.log_snapshots(v)
    for a in range(step, half, step):
        sl = slice(a - step + 1, a + 1)
        v.uav_poses(t[sl], pos[sl], quat[sl])
        v.targets(t[sl], np.array([[[40.0, 30.0, 0.0]]] * (sl.stop - sl.start)))
        v.fleet(t[sl], np.column_stack([1 - t[sl] / 4e11, 1 - t[sl] / 3e11]), 1.0 + 0.1 * np.sin(a))
        v.map_uavs(t[sl], ev.map_px(pos[sl, :, :2].reshape(-1, 2)).reshape(-1, 2, 2))
        v.at(int(t[a]))
        for i in (1, 2):
            v.uav_path(i + 0, 0, pos[:a + 1:10, i - 1])
    for k in range(frames):
        v.at(int(t[half - frames + k]))
        p = pos[half - frames + k, 0]
        v.camera_pose(1, p, 0.5, 0.52, sc.camera.model())
        v.camera_frame(1, _camera_image(k), [(100 + 4 * k, 200, 80, 80)], (98 + 4 * k, 198, 84, 84),
                       (101 + 4 * k, 201, 80, 80), (100 + 4 * k, 200, 80, 80))
        v.target_estimate(1, (40.0, 30.0, 0.0), (40.5, 30.2, 0.0))
        v.continuity(1, 0.5 + k / (2 * frames))
    v.at(int(t[half - 1]))
    v.coop_event(1, "track", "request_opened assist")
    # As the GCS logs it (services/gcs/service.py): UAV 1's sweep open from its 3rd waypoint, in metres.
    v.open_sweep(1, np.asarray(plan.tasks[0].plan.waypoints)[2:], plan.altitude_m, "GCS: UAV 1's sweep is open")
    v.close()
    return v


def test_a_recording_carries_its_blueprint_and_the_views_entities(tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "run.rrd"
    write_recording(rrd)
    r = RrdReader(rrd)
    assert [s.recording_id for s in r.recordings()] == ["view-test"]
    assert len(r.blueprints()) == 1, r.blueprints()  # the layout travels with the file
    paths = {c.entity_path for c in r.stream(store=r.recordings()[0]).to_chunks()}
    for e in ("/world/uav/1/marker", "/world/paths/uav2/0", "/world/search/plan/1", "/map/coverage",
              "/map/subareas", "/map/lanes", "/map/uav/2", "/world/camera/uav1", "/world/camera/uav1/image",
              "/world/camera/uav1/image/boxes", "/world/tracking/uav1", "/fleet/battery/uav2", "/fleet/rtf",
              "/coverage/fraction", "/map/world", "/map/world/open/1", "/timeline/gcs",
              "/tracking/continuity/uav1", "/timeline/uav1"):
        assert e in paths, (e, sorted(paths))
    # The camera images and boxes lie under the pinhole (no "2D visualizers require a pinhole
    # ancestor" in the 3D view), and no 2D entity lies outside map/ and the cameras.
    text = subprocess.run([str(RERUN), "rrd", "print", "-v", str(rrd)], check=True, capture_output=True,
                          text=True, timeout=120).stdout
    assert "Pinhole" in text and "/camera/uav1" not in text.replace("/world/camera/uav1", "")


def test_the_live_stream_gets_every_other_frame_at_half_size(tmp_path):
    """The viewer's stream (a Rerun gRPC receiver saving what it gets) against the file."""
    from rerun.chunk import RrdReader

    port = free_port()
    live = tmp_path / "live.rrd"
    with open(tmp_path / "receiver.log", "wb") as fh:
        rx = subprocess.Popen([str(RERUN), "--port", str(port), "--save", str(live)], stdout=fh,
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (tmp_path / "receiver.log").read_bytes().count(b"Listening"):
            time.sleep(0.1)
        write_recording(tmp_path / "file.rrd", mode="connect", url=f"rerun+http://127.0.0.1:{port}/proxy",
                        frames=12)
        time.sleep(1.5)
    finally:
        stop_group(rx)

    def images(path: Path) -> list[bytes]:
        r = RrdReader(path)
        out = []
        for c in r.stream(store=r.recordings()[0]).to_chunks():
            if c.entity_path == "/world/camera/uav1/image":
                rb = c.to_record_batch()
                for name in rb.schema.names:
                    if name.endswith("EncodedImage:blob"):
                        out += [bytes(x[0]) for x in rb.column(name).to_pylist() if x]
        return out

    import cv2

    full, reduced = images(tmp_path / "file.rrd"), images(live)
    assert len(full) == 12 and len(reduced) == 6, (len(full), len(reduced))
    f0 = cv2.imdecode(np.frombuffer(full[0], np.uint8), cv2.IMREAD_COLOR)
    r0 = cv2.imdecode(np.frombuffer(reduced[0], np.uint8), cv2.IMREAD_COLOR)
    assert f0.shape == (480, 640, 3) and r0.shape == (240, 320, 3)
    assert sum(map(len, reduced)) < sum(map(len, full)) / 4


def test_the_launcher_merges_the_parts_into_one_run_rrd(tmp_path):
    from rerun.chunk import RrdReader

    from services.launcher.launcher import _merge_recordings_of
    from shared.viz import Viz

    write_recording(tmp_path / "run.rrd", run_id="merge-test", frames=0)
    cam = Viz("merge-test", save=tmp_path / "tracker_1.rrd", process="tracker_1")
    cam.at(1_000_000_000)
    cam.camera_frame(1, _camera_image(0), [], None, None, None)
    cam.close()
    net = Viz("merge-test", save=tmp_path / "network.rrd", process="netem")
    net.at(1_000_000_000)
    net.links([[[0, 0, 10], [5, 0, 10]]], [(0, 255, 40)], 0.97)
    net.close()
    merged = _merge_recordings_of(tmp_path)
    assert merged == ["run.rrd", "network.rrd", "tracker_1.rrd"]
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) == ["run.rrd"]
    r = RrdReader(tmp_path / "run.rrd")
    assert [s.recording_id for s in r.recordings()] == ["merge-test"] and len(r.blueprints()) == 1
    paths = {c.entity_path for c in r.stream(store=r.recordings()[0]).to_chunks()}
    assert {"/world/camera/uav1/image", "/world/network/links", "/network/pdr", "/map/coverage"} <= paths
    assert _merge_recordings_of(tmp_path) == []  # one part: left as it is


def test_the_gcs_draws_an_open_sweep_and_its_replan_in_metres_on_the_map(tmp_path):
    """The GCS's re-planning events in its part of the recording (gcs.rrd): the open rest of an
    abandoned sweep (grey), then the re-plan in the new UAV's colour, at the waypoints the GCS
    uploads, in metres under map/world, whose transform (logged by the world) puts metres on the
    map's pixels as the coverage raster has them."""
    from rerun.chunk import RrdReader

    from services.gcs.search import remainder_mission
    from services.gcs.service import GcsService
    from services.world.search_eval import SearchEvaluation
    from shared.bus import BusSettings
    from shared.scenario import load_scenario
    from shared.viz import Viz

    sc = load_scenario(ROOT / "scenarios" / "search_small.yaml")
    svc = GcsService(sc, "replan-test", BusSettings(), tmp_path, "none")
    m1 = svc.missions[1]
    planned = np.asarray(svc.plan.tasks[0].plan.waypoints, dtype=float)
    # The mission's items (1e-7 deg) back in metres: the plan's waypoints.
    assert np.abs(np.asarray(svc._sweep_xy(m1, m1.sweep_first_seq)) - planned).max() < 0.02
    first = m1.sweep_first_seq + 3
    orphan = {"from_uav": 1, "from_item": first, "mission": m1, "why": "tracking"}
    svc._viz_open(10_000_000_000, 1, svc._sweep_xy(m1, first), "GCS: UAV 1's sweep is open")
    svc.replans.append({})
    svc._viz_replan(20_000_000_000, orphan, 2, remainder_mission(sc, m1, first, 2))
    svc.viz.close()
    r = RrdReader(tmp_path / "gcs.rrd")
    assert [x.recording_id for x in r.recordings()] == ["replan-test"]
    chunks = r.stream(store=r.recordings()[0]).to_chunks()
    paths = {c.entity_path for c in chunks}
    assert {"/map/world/open/1", "/map/world/replan/1", "/world/search/replan/1", "/timeline/gcs"} <= paths, paths
    strip = next(c for c in chunks if c.entity_path == "/map/world/replan/1").to_record_batch()
    pts = np.array(strip.column("LineStrips2D:strips").to_pylist()[0][0])
    assert np.abs(pts - planned[3:]).max() < 0.02  # the rest of UAV 1's sweep from the lane it left
    # The world's map frame: metres to the map's pixels, as SearchEvaluation.map_px.
    ev = SearchEvaluation(svc.plan, sc.search.cell_m)
    o, e = ev.map_px(np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert np.allclose(o + (e - o) * planned, ev.map_px(planned))
    v = Viz("replan-test", save=tmp_path / "run.rrd")
    v.map_frame(o, e - o)
    v.close()
    tf = next(c for c in RrdReader(tmp_path / "run.rrd").stream(store=r.recordings()[0]).to_chunks()
              if c.entity_path == "/map/world").to_record_batch()
    assert np.allclose(np.ravel(tf.column("Transform3D:scale").to_pylist()), [*(e - o), 1.0])


def _near(img: np.ndarray, rgb, tol: int = 30) -> np.ndarray:
    return (np.abs(img[..., ::-1].astype(int) - np.array(rgb)) <= tol).all(axis=-1)


# The web viewer is WebAssembly drawn by software GL here: 1.5 min on idle cores, over 2 min
# under load, so it runs in make test-long.
@pytest.mark.long
@pytest.mark.skipif(chromium() is None, reason="Debian's chromium is not installed (make install-test installs it)")
def test_the_web_viewer_shows_every_view_of_a_recording(tmp_path):
    """``rerun --serve-web run.rrd`` in headless Chromium: the layout comes from the recording
    and each view shows its data, found by its colours where the blueprint puts the view."""
    import cv2

    rrd = tmp_path / "run.rrd"
    write_recording(rrd)
    shot = tmp_path / "viewer.png"
    w, h = 1600, 1000
    with serve_rrd(rrd, tmp_path / "serve.log") as (page, _relay), \
            Chromium(w, h, log=tmp_path / "chromium.log") as browser:
        browser.open(page)
        img = None
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # until the map and the camera are drawn
            time.sleep(4)
            img = cv2.imread(str(browser.screenshot(shot)))
            if _near(img, CAMERA_BGR[::-1]).sum() > 2000 and _near(img, (159, 216, 154), 12).sum() > 2000:
                break
    top = int(0.06 * h), int(0.72 * h)  # below the viewer's top bar, above the time series
    left, right = img[top[0]:top[1], :int(0.58 * w)], img[top[0]:top[1], int(0.62 * w):]
    # The 3D view (left): the ground, the plan's lanes in the UAV colours.
    assert _near(left, (90, 120, 70), 25).sum() > 20_000
    # The map (right, top third): covered (green) and not yet covered (red) cells.
    third = right.shape[0] // 3
    assert _near(right[:third], (159, 216, 154), 12).sum() > 2000
    assert _near(right[:third], (232, 120, 110), 12).sum() > 2000
    # The open sweep, drawn in metres under map/world (the map frame's transform): grey.
    assert _near(right[:third], (120, 120, 120), 12).sum() > 200
    # The camera view (right, middle): the image with its boxes.
    assert _near(right[third:2 * third], CAMERA_BGR[::-1]).sum() > 5000
    # The time series (bottom): UAV 1's and 2's battery lines.
    bottom = img[int(0.76 * h):]
    assert _near(bottom, (0, 114, 178), 40).sum() > 50 and _near(bottom, (230, 159, 0), 40).sum() > 50
