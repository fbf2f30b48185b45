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
