"""The barrier's bookkeeping as plain functions."""


UAV_OF = {"uav1": 1, "uav2": 2}


def done(name, tick, phase=None, net_tx=0, finished=False, with_act=True):
    """A participant's PhaseDone for ``tick`` (``phase`` None: the UAV phase)."""
    from shared import messages as m

    uid = UAV_OF.get(name)
    phase = m.Phase.UAV if phase is None else phase
    return m.PhaseDone(participant=name, phase=phase, tick=tick, sim_time_ns=tick * 20, net_tx=net_tx,
                       finished=finished, actuators=act(uid, tick) if (uid and with_act) else None)


def act(uid, tick):
    from shared import messages as m

    return m.ActuatorCommand(uav_id=uid, tick=tick, sim_time_ns=tick * 20, motors=(0.5, 0.5, 0.5, 0.5))


def pkt(src, seq, tick):
    from shared import messages as m

    return m.NetPacket(src=src, dst="*", seq=seq, channel="coop", sim_time_ns=tick * 20, payload=b"")


def test_tick_waits_for_every_registered_participant_and_its_actuators():
    from shared import messages as m
    from services.world.barrier import Barrier

    b = Barrier()
    b.register(m.Phase.UAV, "uav1")
    b.register(m.Phase.UAV, "uav2")
    b.start_tick(0)
    assert b.missing(m.Phase.UAV, UAV_OF) == ["uav1", "uav2"] and not b.complete(m.Phase.UAV, UAV_OF)
    b.report(done("uav1", 0, with_act=False))
    assert b.missing(m.Phase.UAV, UAV_OF) == ["uav1", "uav2"]  # a UAV's report needs its actuators
    b.report(done("uav1", 0))
    assert b.missing(m.Phase.UAV, UAV_OF) == ["uav2"]
    b.report(done("uav2", 0, net_tx=2))
    assert b.missing(m.Phase.UAV, UAV_OF) == ["uav2"]  # two packets announced, none arrived
    b.add_tx(pkt("uav2", 0, 0), 0)
    assert not b.complete(m.Phase.UAV, UAV_OF)
    b.add_tx(pkt("uav2", 1, 0), 0)
    assert b.missing(m.Phase.UAV, UAV_OF) == [] and b.complete(m.Phase.UAV, UAV_OF)


def test_early_reports_carry_over_and_stale_ones_are_counted():
    from shared import messages as m
    from services.world.barrier import Barrier

    b = Barrier()
    b.register(m.Phase.UAV, "uav1")
    b.start_tick(0)
    b.report(done("uav1", 1))
    assert b.missing(m.Phase.UAV, UAV_OF) == ["uav1"]
    b.start_tick(1)
    assert b.missing(m.Phase.UAV, UAV_OF) == []
    b.report(done("uav1", 0))
    assert b.stale_reports == 1


def test_network_phase_and_unregister():
    from shared import messages as m
    from services.world.barrier import Barrier

    b = Barrier()
    b.register(m.Phase.UAV, "uav1")
    b.register(m.Phase.NETWORK, "netem")
    b.start_tick(5)
    assert b.missing(m.Phase.NETWORK, UAV_OF) == ["netem"]
    b.report(done("netem", 5, phase=m.Phase.NETWORK))
    assert b.missing(m.Phase.NETWORK, UAV_OF) == []
    assert b.unregister("uav1") and not b.unregister("uav1")
    assert b.participants() == ("netem",)


def test_finished_needs_everyone():
    from shared import messages as m
    from services.world.barrier import Barrier

    b = Barrier()
    b.register(m.Phase.UAV, "uav1")
    b.register(m.Phase.UAV, "uav2")
    b.start_tick(0)
    b.report(done("uav1", 0, finished=True))
    assert not b.all_finished({"uav1", "uav2"})
    b.report(done("uav2", 0, finished=True))
    assert b.all_finished({"uav1", "uav2"})


def test_world_hot_path_state_fields_decode_to_the_models():
    """The world builds UavStates as positional fields; they must be exactly the UavState models."""
    from shared import messages as m

    import numpy as np

    from shared import codec
    from shared.scenario import Scenario
    from services.world.physics import Physics

    ph = Physics(Scenario.model_validate({"uavs": {"count": 3}}))
    ph.apply_all({1: ((0.6, 0.6, 0.6, 0.6), 0.2), 2: ((0.55, 0.6, 0.5, 0.6), 0.0), 3: ((0.0,) * 4, 0.0)})
    for _ in range(30):
        ph.step_tick()
    msg = codec.decode(m.UavStates, codec.encode_fields(m.UavStates, ph.uav_states_fields(30, 600, {"uav2"})))
    for i, st in enumerate(msg.states, start=1):
        ref = ph.uav_state(i, 30, 600, rx_pending=(i == 2))
        for name in m.UavState.model_fields:
            a, b = getattr(st, name), getattr(ref, name)
            assert np.allclose(a, b, atol=1e-9), (name, a, b)
    assert msg.states[0].position_m[2] > 0.12 and msg.states[2].on_ground
    bad = float("nan")
    import pytest
    with pytest.raises(ValueError, match=r"UAVs \[2\]"):
        ph.apply_all({1: ((0.5,) * 4, 0.0), 2: ((bad, 0.5, 0.5, 0.5), 0.0)})


def test_the_open_circuit_voltage_on_plain_floats_is_np_interp_bit_for_bit():
    # The world's battery step uses cell_open_circuit_v per UAV per tick; it must stay the
    # clamped piecewise-linear table np.interp gives, on the knots and between them.
    import numpy as np

    from services.world.physics import _OCV_SOC, _OCV_V, cell_open_circuit_v

    xs = list(np.linspace(-0.1, 1.1, 2401)) + list(_OCV_SOC)
    xs += [float(np.nextafter(x, d)) for x in _OCV_SOC for d in (-1.0, 2.0)]
    for x in xs:
        assert cell_open_circuit_v(float(x)) == float(np.interp(min(1.0, max(0.0, float(x))), _OCV_SOC, _OCV_V)), x


def test_the_world_takes_in_what_came_before_the_completing_report(tmp_path):
    """A UAV publishes its status, then its report: when the report completes the run's last
    tick, the status queued before it is in the status log (it was lost when the world returned
    as soon as the barrier was complete)."""
    from shared import messages as m
    from shared.bus import BusSettings
    from shared.scenario import load_scenario
    from services.world.server import WorldServer
    from tests.helpers import write_scenario

    sc = load_scenario(write_scenario(tmp_path, "one", uavs__count=1))
    w = WorldServer(sc, "t", BusSettings(), out_dir=None)
    w.barrier.register(m.Phase.UAV, "uav1")
    w.barrier.start_tick(0)
    drain, arrived = w._drain, []

    def drain_then_both_arrive():
        # Both land between the world's look at its queue and its look at the barrier.
        drain()
        if not arrived:
            arrived.append(True)
            w.events.put(("status", m.AgentStatus(uav_id=1, sim_time_ns=0, mode="LAND", armed=False,
                                                  mission_phase="done")))
            w.barrier.report(done("uav1", 0, finished=True))

    w._drain = drain_then_both_arrive
    w._wait_phase(m.Phase.UAV)
    assert [s["mission_phase"] for s in w.status_log] == ["done"]
    assert w.status[1].mission_phase == "done"
