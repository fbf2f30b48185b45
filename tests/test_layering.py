"""The layering as a checked contract (issue 30): import-linter's contracts in pyproject.toml
([tool.importlinter]) hold: no service imports another service's module, shared imports no service,
nothing imports upward, the pure cores import no I/O. And the shared mission vocabulary's MAVLink
numbers are pymavlink's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONTRACTS = ("services are independent", "shared imports no service", "nothing imports upward",
             "pure cores import no I/O")


def test_import_contracts_are_kept():
    lint = Path(sys.executable).with_name("lint-imports")
    r = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    for name in CONTRACTS:  # every contract ran (a renamed or dropped one would pass unnoticed)
        assert f"{name} KEPT" in r.stdout, r.stdout
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in r.stdout, r.stdout


def test_shared_mission_numbers_are_mavlinks():
    from pymavlink.dialects.v20 import ardupilotmega as mav

    import shared.mission as sm

    names = [n for n in dir(sm) if n.startswith("MAV_FRAME_")]
    assert len(names) == 14
    for n in names:
        assert getattr(sm, n) == getattr(mav, n), n
    assert sm.has_location(mav.MAV_CMD_NAV_WAYPOINT) and not sm.has_location(mav.MAV_CMD_DO_CHANGE_SPEED)
    # Importing the vocabulary pulls in no pymavlink (the planners import it).
    code = "import sys, shared.mission, services.gcs.search; sys.exit('pymavlink' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


def test_every_logger_is_named_mtst_service_module():
    """One naming scheme, so that filtering on ``mtst`` (or ``mtst.gcs``) sees every line:
    ``mtst.<service>.<module>`` for services/, ``mtst.shared.<module>`` for shared/."""
    import re

    found = 0
    for path in sorted([*ROOT.glob("services/**/*.py"), *ROOT.glob("shared/**/*.py")]):
        rel = path.relative_to(ROOT)
        if "training" in rel.parts:  # scripts, not services (python services/tracker/training/...)
            continue
        parts = rel.with_suffix("").parts
        want = "mtst." + ".".join(parts[1:] if parts[0] == "services" else parts)
        for name in re.findall(r"getLogger\(([^)]*)\)", path.read_text()):
            assert name == f'"{want}"', (str(rel), name, want)
            found += 1
    assert found >= 20
