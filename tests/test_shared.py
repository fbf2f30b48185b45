"""Pure tests of the shared contracts: schemas, codec, keys, scenario validation."""

import json
import subprocess
import sys

import msgpack
import pytest


def uav_state():
    """One UAV's state at tick 7."""
    from shared import messages as m

    return m.UavState(uav_id=3, tick=7, sim_time_ns=140_000_000, position_m=(1.0, 2.0, 3.0),
                      velocity_m_s=(0.1, 0, 0), quaternion_wxyz=(1, 0, 0, 0), angular_velocity_rad_s=(0, 0, 0.1),
                      specific_force_m_s2=(0, 0, 9.81), battery_voltage_v=12.4, battery_current_a=11.0,
                      battery_remaining=0.9, gimbal_pitch_rad=0.0, on_ground=False)


def all_models():
    from shared import messages as m

    return [c for c in vars(m).values() if isinstance(c, type) and issubclass(c, m.Message) and c is not m.Message]


def test_every_model_is_frozen_strict_and_documented():
    ids = set()
    for cls in all_models():
        assert cls.model_config["frozen"] and cls.model_config["extra"] == "forbid", cls
        assert cls.SCHEMA_ID not in ids, f"duplicate SCHEMA_ID {cls.SCHEMA_ID}"
        ids.add(cls.SCHEMA_ID)
        for name, f in cls.model_fields.items():
            assert f.description, f"{cls.__name__}.{name} has no description (unit and frame)"
        if "sim_time_ns" in cls.model_fields:
            assert cls.model_fields["sim_time_ns"].annotation is int


def test_codec_round_trip_nested_and_flat():
    from shared import codec, messages as m

    assert codec.decode(m.UavState, codec.encode(uav_state())) == uav_state()
    bundle = m.NetBundle(dst="uav2", tick=3, sim_time_ns=60, packets=(
        m.NetDelivery(src="uav1", seq=0, channel="coop", sent_ns=40, delivered_ns=60, payload=b"\x00\xff"),))
    assert codec.decode(m.NetBundle, codec.encode(bundle)) == bundle
    cmd = m.ActuatorCommand(uav_id=1, tick=3, sim_time_ns=60, motors=(0.1, 0.2, 0.3, 0.4))
    d2 = m.PhaseDone(participant="uav1", phase=m.Phase.UAV, tick=3, sim_time_ns=60, actuators=cmd)
    assert codec.decode(m.PhaseDone, codec.encode(d2)) == d2
    d3 = m.PhaseDone(participant="uav1", phase=m.Phase.UAV, tick=3, sim_time_ns=60)
    assert codec.decode(m.PhaseDone, codec.encode(d3)).actuators is None
    done = m.PhaseDone(participant="netem", phase=m.Phase.NETWORK, tick=3, sim_time_ns=60, delivered_to=("uav1",))
    assert codec.decode(m.PhaseDone, codec.encode(done)) == done


def test_partial_decode_validates_the_part():
    from shared import codec, messages as m

    bundle = m.UavStates(tick=7, sim_time_ns=140_000_000, states=(uav_state(), uav_state()))
    tick, t, states = codec.unpack(m.UavStates, codec.encode(bundle))
    assert tick == 7 and codec.from_fields(m.UavState, states[1]) == uav_state()
    states[1][0] = 0
    with pytest.raises(codec.DecodeError, match=r"UavState\.uav_id"):
        codec.from_fields(m.UavState, states[1])
    with pytest.raises(codec.DecodeError, match="schema id"):
        codec.unpack(m.UavStates, codec.encode(uav_state()))


def test_codec_is_compact():
    from shared import codec

    assert len(codec.encode(uav_state())) < 0.7 * len(uav_state().model_dump_json())


@pytest.mark.parametrize("payload, needle", [
    (b"\xc1garbage", "not MessagePack"),
    (msgpack.packb({"a": 1}), "non-empty array"),
    (msgpack.packb([4, "x"]), "schema id 4, expected 2"),
    (msgpack.packb([2, 1, 2]), "expected an array of"),
])
def test_codec_rejects_malformed(payload, needle):
    from shared import codec, messages as m

    with pytest.raises(codec.DecodeError, match=needle):
        codec.decode(m.UavState, payload)


def test_codec_validation_error_names_field():
    from shared import codec, messages as m

    arr = msgpack.unpackb(codec.encode(uav_state()))
    arr[1] = -5  # uav_id must be >= 1
    with pytest.raises(codec.DecodeError, match=r"UavState\.uav_id"):
        codec.decode(m.UavState, msgpack.packb(arr))


def test_keys_have_schemas_and_wildcards_match():
    from shared import messages as m
    from shared.keys import KEY_SCHEMAS, Keys, schema_for

    k = Keys("run-1")
    assert schema_for(k, k.uav_states()) is m.UavStates
    assert schema_for(k, k.clock()) is m.Tick
    assert schema_for(k, k.net_rx("uav9")) is m.NetBundle
    assert schema_for(k, k.phase_done("uav1")) is m.PhaseDone
    with pytest.raises(KeyError):
        schema_for(k, "mtst/run-1/nothing/here")
    import zenoh
    assert zenoh.KeyExpr(k.phase_done()).intersects(zenoh.KeyExpr(k.phase_done("uav3")))
    assert not zenoh.KeyExpr(k.phase_done()).intersects(zenoh.KeyExpr(k.uav_states()))
    assert not zenoh.KeyExpr(k.clock(m.Phase.UAV)).intersects(zenoh.KeyExpr(k.clock(m.Phase.NETWORK)))
    assert zenoh.KeyExpr(k.target_truth()).intersects(zenoh.KeyExpr(k.target_truth(1)))
    assert not zenoh.KeyExpr(k.uav_states()).intersects(zenoh.KeyExpr(k.target_truth()))
    assert set(KEY_SCHEMAS.values()) >= {m.Tick, m.UavStates, m.PhaseDone, m.NetBundle}
    assert k.parse_participant_token(k.participant_token(m.Phase.UAV, "uav3")) == (m.Phase.UAV, "uav3")
    with pytest.raises(ValueError):
        Keys("bad/run")


def test_scenarios_in_repo_are_valid():
    from shared.scenario import load_scenario

    for name in ("hover", "paper"):
        sc = load_scenario(f"scenarios/{name}.yaml")
        assert sc.uavs.count == 9
        assert sc.substeps * sc.physics_dt_ns == sc.period_ns
        assert sc.timing.physics_rate_hz >= 500
    paper = load_scenario("scenarios/paper.yaml")
    assert paper.mission.altitude_m == 10 and paper.mission.speed_m_s == 8


@pytest.mark.parametrize("data, needle", [
    ({"uavs": {"count": 0}}, "uavs.count"),
    ({"uavs": {"cuont": 3}}, "uavs.cuont: unknown key"),
    ({"mission": {"altitude_m": -10}}, "mission.altitude_m"),
    ({"timing": {"sync_period_ms": 3, "physics_rate_hz": 500}}, "whole number of physics steps"),
    ({"mission": {"idle_uavs": [12]}, "uavs": {"count": 9}}, "idle_uavs names UAV 12"),
    ({"bogus": 1}, "bogus: unknown key"),
    ({"tracking": {"search_ahead_min_m": 3}}, "tracking.search_ahead_min_m needs tracking.search_range_m"),
    ({"tracking": {"search_ahead_min_m": 12, "search_range_m": 12}}, "the band would be empty"),
    ([1, 2], "top level must be a mapping"),
])
def test_broken_scenarios_name_the_field(data, needle):
    from shared.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.").replace("(", r"\(")):
        parse_scenario(data, "test.yaml")


def test_schema_command_prints_json_schema():
    out = subprocess.run([sys.executable, "-m", "services.cli", "schema"], capture_output=True, text=True, check=True)
    schema = json.loads(out.stdout)
    assert "uavs" in schema["properties"] and "timing" in schema["properties"]


def test_yaml_errors_name_the_file(tmp_path):
    from shared.scenario import ScenarioError, load_scenario

    p = tmp_path / "broken.yaml"
    p.write_text("uavs: [unclosed\n")
    with pytest.raises(ScenarioError, match="broken.yaml: not valid YAML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")


def test_agent_hot_path_done_payload_equals_the_models():
    from shared import codec, messages as m

    from services.uav_agent.agent import done_fields

    def done_payload(*args):
        return codec.encode_fields(m.PhaseDone, done_fields(*args))

    b = done_payload("uav4", 4, 12, 240_000_000, 1, True, (0.5, 0.25, 0.125, 1.0), 0.3)
    ref = m.PhaseDone(participant="uav4", phase=m.Phase.UAV, tick=12, sim_time_ns=240_000_000, net_tx=1,
                      finished=True, actuators=m.ActuatorCommand(uav_id=4, tick=12, sim_time_ns=240_000_000,
                                                                 motors=(0.5, 0.25, 0.125, 1.0), gimbal_pitch_rad=0.3))
    assert codec.decode(m.PhaseDone, b) == ref
    assert b == codec.encode(ref)
    with pytest.raises(codec.DecodeError, match="actuators.motors"):
        codec.decode(m.PhaseDone, done_payload("uav4", 4, 12, 0, 0, False, (float("nan"), 0, 0, 0), 0.0))


def test_a_host_of_several_agents_sends_their_reports_as_one_batch():
    from shared import codec, messages as m

    from services.uav_agent.agent import done_fields

    fields = [done_fields(f"uav{u}", u, 7, 140_000_000, 0, False, (0.5,) * 4, 0.0) for u in (2, 3)]
    batch = codec.decode(m.PhaseDoneBatch, codec.encode_fields(m.PhaseDoneBatch, ["agents-2_3", fields]))
    assert batch.host == "agents-2_3"
    assert [d.participant for d in batch.reports] == ["uav2", "uav3"]
    assert [d.actuators.uav_id for d in batch.reports] == [2, 3]
    assert batch.reports[1] == codec.decode(m.PhaseDone, codec.encode_fields(m.PhaseDone, fields[1]))
    with pytest.raises(codec.DecodeError, match="PhaseDoneBatch.reports"):
        codec.decode(m.PhaseDoneBatch, codec.encode_fields(m.PhaseDoneBatch, ["agents-2_3", []]))
    with pytest.raises(codec.DecodeError, match=r"PhaseDoneBatch.reports.1.actuators.motors"):
        bad = done_fields("uav3", 3, 7, 0, 0, False, (float("nan"), 0, 0, 0), 0.0)
        codec.decode(m.PhaseDoneBatch, codec.encode_fields(m.PhaseDoneBatch, ["agents-2_3", [fields[0], bad]]))
