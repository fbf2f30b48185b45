"""The digest guard of the layering refactor (issue 30): short whole runs whose ``state_digest``
(metrics.json: every tick's full physics state, hashed by the world) must equal the value recorded
on the code before the refactor began (commit e65ed85).

A refactor moves code; it changes no behaviour, so every digest stays. The runs are chosen to pass
through the code the refactor moves without the camera detector's model (a new learned model is a
deliberate behaviour change, issue 25): a square mission (world, agents, mission layer, autopilot),
a search through the network emulator (the GCS's planning and upload, netem, the search plan the
world and launcher use) and a tracking slice on the cascade detector (the tracker's scene render
built from the world's scene description, the onboard tracker and guidance).

A deliberate behaviour change (a new planner, a new detector) may re-record an affected digest, in
its own commit that says why; a refactor never does.
"""

from __future__ import annotations

import hashlib

import pytest

pytestmark = pytest.mark.slow

# name -> (base scenario, overrides, state_digest recorded at e65ed85)
RECORDED = {
    "hover3": ("hover", dict(uavs__count=3, timing__duration_s=25.0, mission__square_side_m=10.0,
                             mission__hover_s=1.0),
               "646fb1d436072d192ad04936a266d642fa951e4241a338a941fce253b43ce9ec"),
    "search_netem": ("search_small", dict(network__backend="netem"),
                     "830b29c3051a6f9b45df9e6b33740ac30b0bfd5d715426051972c0a1854c9950"),
    "track_cascade": ("track_small", dict(tracking__detector="cascade", tracking__search_fps=2.0,
                                          timing__duration_s=30.0),
                      "b298f461af243f707f0f453501bcd9295b3825cd65ee0967aca6b32230ee8231"),
}
# The tracking slice's camera record (camera_frames_uav1.csv: each processed frame's detections and
# the target's projected box) hashed too: the physics digest does not see the render (no track is
# confirmed this early), the cascade's detections on the rendered frames do.
FRAMES_RECORDED = {"track_cascade": "1ca28a21b1c704d2da6e6a4d09bfc6d81eac33b4517750df6cfc0e432f7bc6b4"}


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_state_digest_as_recorded_before_the_refactor(name, tmp_path, make_scenario, run_to_end):
    base, overrides, want = RECORDED[name]
    met = run_to_end(make_scenario(name, base=base, **overrides), tmp_path / name)
    assert met["_exit"] == 0 and met["end_reason"] in ("completed", "time_limit"), met["_output"][-3000:]
    got = {"state": met["state_digest"]}
    if name in FRAMES_RECORDED:
        got["frames"] = hashlib.sha256((tmp_path / name / "camera_frames_uav1.csv").read_bytes()).hexdigest()
    want_all = {"state": want, **({"frames": FRAMES_RECORDED[name]} if name in FRAMES_RECORDED else {})}
    assert got == want_all, (name, got, met["barrier"]["ticks"])
