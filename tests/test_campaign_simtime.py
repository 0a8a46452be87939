"""The event-driven simulated-time engine gives IDENTICAL results to one gateway cycle per step.

Both engines (``SimBench.run(mode="event")`` and ``mode="cycle"``, the back-to-back harness's
schedule) run the same cases -- operator events, TC1 requests, send-path faults including a frame
delay, an emulator fault that trips the watchdog -- and must agree exactly: the model outputs at
every step, every frame in both directions (time, identifier, bytes), every event, the summary's
gear changes and peaks.  The stock python-can virtual bus gives the same frames as the lock-step bus.
"""
from __future__ import annotations

import can
import numpy as np
import pytest

import powertrain
from gateway.campaign.capture import CaptureSink
from gateway.campaign.operator import CaseOperator
from gateway.campaign.simtime import SIM_WALL_OFFSET_NS, SimBench
from gateway.faultinject import FaultUnit, make_fault
from gateway.mapping import load_mapping
from powertrain.scenario import parse_scenario


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


def _scenario(seconds=6.0):
    return parse_scenario({"scenario": {"name": "eq", "duration_s": seconds},
                           "accel_pedal_pct": {"time_s": [0.0, 0.6, 1.4, 3.0, 3.2], "value": [0, 0, 100, 100, 40]},
                           "brake_pedal_pct": {"time_s": [0.0, 4.5, 4.8], "value": [0, 0, 30]},
                           "operator": {"time_s": [0.0, 0.0, 0.2], "event": ["mode_manual", "lever_N", "lever_F"]}})


def _run(mapping, mode, *, faults=(), ecm_faults=(), requests=(), seconds=6.0, bus_factory=None):
    model = powertrain.Model(powertrain.load_params(), dt_s=0.001)
    sc = _scenario(seconds)
    kw = {"bus_factory": bus_factory} if bus_factory else {}
    holder = {}
    sink = CaptureSink(trace_rate_hz=1000.0, capacity=int(seconds * 1000) + 8,
                       now_ns=lambda: holder["b"].t + SIM_WALL_OFFSET_NS if "b" in holder else SIM_WALL_OFFSET_NS)
    b = SimBench(mapping, model, CaseOperator(sc, 1000.0, requests), sink=sink, faults=FaultUnit(faults),
                 ecm_faults=ecm_faults, **kw)
    holder["b"] = b
    b.run(seconds, mode)
    s = b.summary()
    b.close()
    return s, sink


CASES = {
    "faults and requests": dict(
        faults=[make_fault("freeze", "ETC1.TransOutputShaftSpeed", start_s=2.0, duration_s=1.0),
                make_fault("delay", "EEC1", start_s=3.0, duration_s=0.5, delay_ms=3),
                make_fault("noise", "CCVS1.WheelBasedVehicleSpeed", sigma=2.0, seed=3),
                make_fault("drop_k_of_n", "EEC2", k=1, n=3, at="next_shift")],
        requests=[(1.0, 2), (4.0, 1)]),
    "watchdog hold and release": dict(ecm_faults=["silent:2.0:0.6"]),
    "bus silent": dict(faults=[make_fault("bus_silent", start_s=1.5, duration_s=0.4)]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_event_engine_is_identical_to_one_cycle_per_step(mapping, name):
    a, sa = _run(mapping, "cycle", **CASES[name])
    b, sb = _run(mapping, "event", **CASES[name])
    ta, ra = sa.trace()
    tb, rb = sb.trace()
    assert len(ta) == 6000 and np.array_equal(ta, tb)
    assert np.array_equal(ra, rb, equal_nan=True)            # every model output at every step
    assert sa.frames == sb.frames and len(sa.frames) > 2500   # both directions: time, id, bytes
    assert [e for e in sa.events if e[1] != "start"] == [e for e in sb.events if e[1] != "start"]
    for key in ("gear_changes", "peak_fore_aft_accel_mps2", "peak_fore_aft_decel_mps2", "cycles", "watchdog", "tx"):
        assert a[key] == b[key], key
    assert a["ecm"]["selected_gears"] == b["ecm"]["selected_gears"]
    assert b["engine"]["full_cycles"] < 0.6 * a["engine"]["full_cycles"]   # it did skip cycles


def test_runs_are_deterministic(mapping):
    _, s1 = _run(mapping, "event", **CASES["faults and requests"])
    _, s2 = _run(mapping, "event", **CASES["faults and requests"])
    assert s1.frames == s2.frames
    assert s1.events == s2.events


def test_everything_logged_at_start_is_on_the_simulated_clock(mapping):
    """The start event and the J1939 claims are logged inside Gateway.start: on the simulated clock's own log-time
    base (GatewayConfig.wall_offset_ns), not an offset measured against the real clock (which put the start event
    93 million seconds into a case, by a different number of ns in every process)."""
    from gateway.campaign.simtime import SIM_T0_NS  # noqa: PLC0415

    _, sink = _run(mapping, "event")
    start = [e for e in sink.events if e[1] == "start"]
    assert [e[0] for e in start] == [SIM_T0_NS + SIM_WALL_OFFSET_NS]
    j1939 = [e[0] - (SIM_T0_NS + SIM_WALL_OFFSET_NS) for e in sink.events if e[1].startswith("j1939")]
    assert j1939 and all(0 <= dt <= 6 * 10**9 for dt in j1939), j1939     # within the 6 s run


def test_stock_virtual_bus_gives_the_same_frames(mapping):
    def virtual(channel):
        return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    _, sa = _run(mapping, "cycle", seconds=6.0, requests=[(1.0, 2)])
    _, sb = _run(mapping, "cycle", seconds=6.0, requests=[(1.0, 2)], bus_factory=virtual)
    assert sa.frames == sb.frames
    assert np.array_equal(sa.trace()[1], sb.trace()[1], equal_nan=True)


SHIPPED_CASES = ("1F->2F full pedal", "3F->1F half pedal", "2R->2F full pedal")


def test_shipped_cases_kpis_identical_across_engines_and_to_the_baseline(mapping):
    """The speed work on the event engine changes no KPI: tolerance 0 against one gateway cycle per step,
    and against the shipped baseline (made by the event engine) while the parameters are those it was
    made with (tests/test_campaign_baseline.py says when it is stale)."""
    import json
    from pathlib import Path

    from gateway.campaign.baseline import case_kpis
    from gateway.campaign.runner import SimTarget
    from gateway.campaign.schema import load_campaign

    camp = load_campaign(Path(__file__).resolve().parents[1] / "campaigns" / "shift_quality.toml")
    cases = [c for c in camp.cases if c.name in SHIPPED_CASES]
    ev, cy = SimTarget(camp, mapping=mapping, mode="event"), SimTarget(camp, mapping=mapping, mode="cycle")
    assert camp.baseline is not None
    base = json.loads(camp.baseline.read_text())
    current = base["provenance"]["shift_quality"]["param_digest"] == powertrain.load_params().digest()
    for case in cases:
        a, b = ev.run_case(case), cy.run_case(case)
        ka, kb = case_kpis(a), case_kpis(b)
        assert ka is not None and repr(ka) == repr(kb), case.name            # every KPI, bit for bit
        assert b.summary["engine"]["full_cycles"] > 1.5 * a.summary["engine"]["full_cycles"]
        if current:
            assert case_kpis(a, camp.baseline_kpis) == base["campaigns"]["shift_quality"][case.name], case.name


def test_an_unknown_engine_is_refused_by_name(mapping):
    """The engines are a registry (simtime.ENGINES), chosen once per run."""
    from gateway.campaign.simtime import ENGINES

    assert set(ENGINES) == {"cycle", "event"}
    with pytest.raises(ValueError, match=r"mode must be one of \['cycle', 'event'\], not 'fast'"):
        _run(mapping, "fast")
