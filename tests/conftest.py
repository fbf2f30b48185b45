"""Fixtures shared by the tests.

Whole runs: ``make_scenario`` writes a scenario (a shipped one with overrides) into the test's
tmp_path, ``start_run`` starts `mtst run` on it, ``run_to_end`` runs it to its end and returns its
metrics. Every run a test started is stopped when the test ends (Ctrl-C, then SIGKILL for what is
left), so a failed test does not leave a fleet running on the cores the next tests need.

The helpers these build on (tests/helpers.py) import heavy modules only where they are used:
collecting the tests imports no simulator, bus, renderer or service.

Markers (pyproject.toml): ``slow`` whole runs with real processes; ``long`` the long whole runs,
left out of ``make test`` and run by ``make test-long`` before an issue is resolved; ``paper`` and
``paper_full`` the paper scenario (``make test-paper``, ``make test-paper-full``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests import helpers

# As the services set them, before any test imports mujoco or pymavlink (they read them at import):
# headless rendering, and MAVLink 2 for pymavlink.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MAVLINK20", "1")


@pytest.fixture
def make_scenario(tmp_path):
    """``make_scenario(name, base="hover", **overrides) -> Path``: scenarios/<base>.yaml with
    ``section__key=value`` overrides and free MAVLink ports, written to tmp_path/<name>.yaml."""

    def make(name: str, base: str = "hover", **overrides) -> Path:
        return helpers.write_scenario(tmp_path, name, base, **overrides)

    return make


@pytest.fixture
def start_run():
    """``start_run(scenario, out, *mtst_run_args, router_port=None, run_id=None) -> helpers.Run``:
    `mtst run` started in a subprocess; stopped at the end of the test if it still runs."""
    runs: list[helpers.Run] = []

    def start(scenario: Path, out: Path, *extra: str, **kw) -> helpers.Run:
        r = helpers.Run(scenario, out, *extra, **kw)
        runs.append(r)
        return r

    yield start
    for r in runs:
        r.stop()


@pytest.fixture
def run_to_end(start_run):
    """``run_to_end(scenario, out, *mtst_run_args, timeout=600) -> dict``: the run's metrics.json,
    with its exit status under ``_exit`` and the launcher's output under ``_output``."""

    def run(scenario: Path, out: Path, *extra: str, timeout: float = 600) -> dict:
        r = start_run(scenario, out, *extra)
        code = r.wait(timeout)
        assert (out / "metrics.json").exists(), r.output
        met = r.metrics()
        met["_exit"] = code
        met["_output"] = r.output
        return met

    return run
