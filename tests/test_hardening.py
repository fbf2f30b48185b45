"""Bad input gets a clear error: scenario files, bus payloads, reports from outside the run."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import msgpack
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from shared import messages as m

ROOT = Path(__file__).resolve().parents[1]
PAPER = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())


# --------------------------------------------------------------------------- scenario files
def _write(tmp: Path, content: bytes | str) -> Path:
    p = tmp / "bad.yaml"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return p


BAD_FILES = {
    "binary": (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)), "binary file"),
    "latin-1": ("name: caf\xe9\n".encode("latin-1"), "not UTF-8"),
    "empty": (b"", "empty"),
    "null": (b"null\n", "empty"),
    "a list": (b"- 1\n- 2\n", "must be a mapping"),
    "duplicate key": (b"name: a\nseed: 1\nseed: 2\n", "duplicate key 'seed'"),
    "huge file": (b"name: " + b"a" * (2 << 20) + b"\n", "larger than"),
    "long name": (b"name: " + b"a" * 5000 + b"\n", "name"),
    "deep nesting": (b"name: x\nuavs: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested"),
    "huge vertex": (b"mission: {kind: search}\nsearch: {region_m: [[0, 0], [1.0e308, 0], [0, -1.0e308]]}\n",
                    "region_m"),
    "nan vertex": (b"mission: {kind: search}\nsearch: {region_m: [[0, 0], [.nan, 0], [0, 10]]}\n", "region_m"),
    "5000-digit seed": (b"seed: " + b"7" * 5000 + b"\n", "line 1, column 7"),
    "infinite duration": (b"timing: {duration_s: .inf}\n", "duration_s"),
    "yes for a count": (b"uavs: {count: yes}\n", "boolean"),
    "huge region": (b"mission: {kind: search}\nsearch: {region_m: [[0, 0], [1.0e6, 0], [1.0e6, 1.0e6], [0, 1.0e6]]}\n",
                    "km^2"),
    "non-string key": (b"{1: 2}\n", "not a string"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_scenario_file_gets_a_clear_error_naming_the_cause(tmp_path, case):
    from shared.scenario import ScenarioError, load_scenario

    content, expect = BAD_FILES[case]
    t0 = time.monotonic()
    with pytest.raises(ScenarioError) as e:
        load_scenario(_write(tmp_path, content))
    assert time.monotonic() - t0 < 5.0
    assert expect in str(e.value), str(e.value)
    assert "bad.yaml" in str(e.value)


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PATHS = sorted(set(_paths(PAPER)), key=str)
JUNK = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=50),
                 st.lists(st.floats(allow_nan=True), max_size=5), st.dictionaries(st.text(max_size=5), st.integers(),
                                                                                   max_size=3))


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), JUNK), min_size=1, max_size=4))
def test_any_mutation_of_a_scenario_validates_or_gets_a_scenario_error(edits):
    import copy
    from shared.scenario import ScenarioError, parse_scenario

    data = copy.deepcopy(PAPER)
    for path, value in edits:
        node = data
        try:
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        sc = parse_scenario(data, "fuzz")
    except ScenarioError:
        return
    # What validates is finite and within its bounds.
    assert math.isfinite(sc.timing.duration_s) and 1 <= sc.uavs.count <= 200


# --------------------------------------------------------------------------- bus payloads
def _state(**over) -> m.UavState:
    base = dict(uav_id=1, tick=3, sim_time_ns=60_000_000, position_m=(1.0, 2.0, 3.0), velocity_m_s=(0.0, 0.0, 0.0),
                quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0), specific_force_m_s2=(0.0, 0.0, 9.8),
                battery_voltage_v=16.0, battery_current_a=1.0, battery_remaining=0.9, gimbal_pitch_rad=0.0,
                on_ground=False, rx_pending=False)
    return {**base, **over}


@pytest.mark.parametrize("field, value", [
    ("position_m", (float("nan"), 0.0, 0.0)), ("position_m", (1e12, 0.0, 0.0)),
    ("velocity_m_s", (0.0, float("inf"), 0.0)), ("quaternion_wxyz", (2.0, 0.0, 0.0, 0.0)),
    ("battery_current_a", float("nan")), ("tick", 2**63 - 1), ("uav_id", 99999),
])
def test_physically_impossible_states_are_malformed(field, value):
    from shared import codec, messages as m

    fields = list(_state(**{field: value}).values())
    with pytest.raises(codec.DecodeError):
        codec.from_fields(m.UavState, fields)
    codec.from_fields(m.UavState, list(_state().values()))  # the same state, sane, is fine


def test_oversized_strings_and_payloads_are_malformed():
    from shared import codec, messages as m

    status = [1, 0, "X" * 1_000_000, True, "sweep", ""]
    with pytest.raises(codec.DecodeError):
        codec.decode(m.AgentStatus, msgpack.packb([m.AgentStatus.SCHEMA_ID, *status]))
    pkt = ["uav1", "*", 0, "coop", 0, b"\0" * (m.PAYLOAD_MAX_BYTES + 1)]
    with pytest.raises(codec.DecodeError):
        codec.decode(m.NetPacket, msgpack.packb([m.NetPacket.SCHEMA_ID, *pkt]))


# shared.messages' models, by name (imported in the test, not at collection)
MODELS = ("Tick", "UavStates", "PhaseDone", "PhaseDoneBatch", "NetPacket", "NetBundle", "TargetTruth",
          "AgentStatus", "RunEnd", "Progress", "StopRequest", "TrackerReport", "CoopEvent", "Heartbeat")
LEAF = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2**63), max_value=2**64 - 1),
                 st.floats(), st.text(max_size=20), st.binary(max_size=20))
VALUE = st.recursive(LEAF, lambda inner: st.lists(inner, max_size=6), max_leaves=30)


@settings(max_examples=2000, deadline=None)
@given(st.sampled_from(MODELS), st.lists(VALUE, max_size=16), st.booleans())
def test_any_payload_decodes_or_raises_decode_error(model, fields, right_id):
    from shared import codec, messages as m

    model = getattr(m, model)
    data = msgpack.packb([model.SCHEMA_ID if right_id else 999, *fields], use_bin_type=True)
    try:
        msg = codec.decode(model, data)
    except codec.DecodeError:
        return
    assert isinstance(msg, model)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_are_a_decode_error(data):
    from shared import codec, messages as m

    try:
        codec.decode(m.UavStates, data)
    except codec.DecodeError:
        pass


# --------------------------------------------------------------------------- the barrier
def test_reports_far_ahead_of_the_clock_are_dropped_and_counted():
    from shared import messages as m
    from services.world.barrier import EARLY_TICKS, Barrier

    b = Barrier()
    b.register(m.Phase.UAV, "gcs")
    b.start_tick(10)
    for t in (10 + EARLY_TICKS + 1, 2**40):
        b.report(m.PhaseDone(participant="gcs", phase=m.Phase.UAV, tick=t, sim_time_ns=0))
    assert b.future_reports == 2 and not b._early
    b.report(m.PhaseDone(participant="gcs", phase=m.Phase.UAV, tick=11, sim_time_ns=0))
    assert len(b._early) == 1  # the next tick's report is kept for it


def test_an_agents_malformed_radio_payloads_reach_its_counts():
    """A well-formed bundle whose payloads do not decode (or name no channel the agent knows) is
    counted per UAV in the process's counts (metrics.json ``rejected``), not only logged."""
    from services.uav_agent.agent import AgentHost
    from shared import messages as m
    from shared.bus import BusSettings
    from shared.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "hover.yaml")
    host = AgentHost(sc, [1, 2], "t", BusSettings())
    bad = [m.NetDelivery(src="uav2", seq=i, channel=ch, sent_ns=0, delivered_ns=1, payload=b"\x93garbage")
           for i, ch in enumerate(("coop", "detect", "nonsense"))]
    host.agents[1]._deliver(m.NetBundle(dst="uav1", tick=1, sim_time_ns=20_000_000, packets=tuple(bad)), None)
    counts = host.counts()
    assert counts.get("radio:uav1") == 3, counts
    assert "radio:uav2" not in counts, counts
