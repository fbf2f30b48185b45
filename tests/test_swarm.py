"""The swarm scenarios (issue 31): 100 and 200 UAVs load, their searches plan, and the launcher
groups their agents into one process per core."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("name,count", [("swarm100", 100), ("swarm200", 200)])
def test_swarm_scenarios_plan_and_group(name, count):
    from services.gcs.search import plan_search
    from services.launcher.launcher import default_layout
    from shared.scenario import MissionKind, NetworkBackend, load_scenario

    sc = load_scenario(f"scenarios/{name}.yaml")
    assert sc.uavs.count == count and sc.mission.kind == MissionKind.SEARCH
    assert sc.network.backend == NetworkBackend.NETEM and not sc.tracking.enabled  # radio on, no cameras
    plan = plan_search(sc)
    assert len(plan.tasks) == count
    agents, _ = default_layout(count, 0, 2)
    assert -(-count // agents) == 2  # two agent processes on two cores


# Digests of the world's physics stepped under seeded random motor commands (state fields included),
# recorded before the physics model lost the UAVs' visual geoms (issue 31): the dynamics must not change.
PHYSICS_DIGESTS = {"hover": (400, "a98a746cf20adfd5"), "track_small": (200, "88a70831b305d62d"),
                   "swarm100": (100, "9561e313e2362f98")}


@pytest.mark.parametrize("name", sorted(PHYSICS_DIGESTS))
def test_physics_digest_as_recorded(name):
    import hashlib

    import numpy as np

    from services.world.physics import Physics
    from shared.scenario import load_scenario

    ticks, want = PHYSICS_DIGESTS[name]
    sc = load_scenario(f"scenarios/{name}.yaml")
    ph = Physics(sc)
    rng = np.random.Generator(np.random.PCG64(5))
    h = hashlib.sha256()
    for k in range(ticks):
        u = rng.uniform(0.45, 0.75, size=(sc.uavs.count, 4))
        ph.apply_all({i + 1: (tuple(u[i]), 0.1) for i in range(sc.uavs.count)})
        ph.step_tick()
        ph.digest_update(h)
        h.update(repr(ph.uav_states_fields(k, k * sc.period_ns, ())).encode())
    assert h.hexdigest()[:16] == want
