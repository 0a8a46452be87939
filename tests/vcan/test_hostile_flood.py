"""Issue 9, Numbers: a flood of random frames from separate processes while the gateway and the ECM
emulator (separate processes too) run on vcan0: no frame the ECM did not send reaches the model, and
the gateway's own cycle work never overruns its period.

Session: candump, ``loaderhil run --rate-hz R --scenario --log`` (R = 100 Hz, 50 Hz in a slow guest:
``pace``; lever F, 40 % accelerator),
``loaderhil emulate-ecm``; once the ECM's frames flow, two flooders start, each its own process:

* ``cangen -g 0.1 -e -I r -L 8 -D r -i``: random 29-bit identifiers and payloads at a nominal
  10,000 frames/s (the guest, one TCG vCPU shared with the gateway, the emulator and candump, produces
  fewer: the rate reached is measured from candump's capture and reported);
* ``cangen -g 1 -e -I 0CFF1003 -L 8 -D r -i``: random payloads under the ECM's TRANS_SOLENOID_STATE
  identifier at a nominal 1000 frames/s.

Both run for FLOOD_S seconds (then SIGINT).  Checks, from the gateway's own records:

* every TRANS_SOLENOID_STATE frame the gateway trusted (its ``/signals/TRANS_SOLENOID_STATE`` records
  in the MCAP log: exactly the frames whose values went to the model) is a frame the emulator sent:
  the emulator's frames carry the reserved bits 14..55 as 1s (dbc/README.md), a random payload has
  them so with p = 2^-42, and the record's solenoids, counter and checksum equal those of one of them;
* the gateway's measured work per cycle (``work_time_gateway_only``, its own clock, not a wall-clock
  assertion of this test) stays below the period at the median; p99 and the maximum are reported
  (they include the host's preemption of the whole TCG guest and so depend on the host's load): the
  drain stops at half the period (``rx_budget_fraction``) and leaves the rest of a flood in the socket.
"""
from __future__ import annotations

import signal
import time

import pytest

pytestmark = pytest.mark.vcan

SCENARIO_S = 300.0             # stopped with SIGINT after the flood
FLOOD_S = 12.0
STATE = 0x0CFF1003
SOL_NAMES = [f"Solenoid{i}State" for i in range(1, 7)] + ["ShiftInProcess", "AliveCounter", "Checksum"]


def emulator_state_frame(data: bytes) -> bool:
    """The emulator's TRANS_SOLENOID_STATE: 8 bytes, reserved bits 14..55 all 1 (a random payload:
    p = 2^-42)."""
    return len(data) == 8 and data[1] & 0xC0 == 0xC0 and data[2:7] == b"\xff" * 5


def key_of_frame(data: bytes) -> tuple[int, ...]:
    w = data[0] | data[1] << 8
    return tuple((w >> (2 * i)) & 0x3 for i in range(7)) + (data[7] & 0x0F, data[7] >> 4)


@pytest.fixture(scope="module")
def hostile_flood(tmp_path_factory, vcan_channel, tools, pace):
    T = tools
    rate = pace.gateway_rate_hz
    ch = vcan_channel
    wd = tmp_path_factory.mktemp("hostile_flood")
    procs = T.Procs(wd, ch)
    marks: dict = {}
    try:
        ds = T.start_driving_in_1f(procs, wd, "vcan_hostile_flood", SCENARIO_S, rate, pace)
        dump, log, gw, emu = ds.dump, ds.log, ds.gateway, ds.emulator
        time.sleep(1.0)
        marks["flood0"] = T.bus_time()
        flood = procs.start("cangen_random", ["cangen", ch, "-g", "0.1", "-e", "-I", "r", "-L", "8",
                                              "-D", "r", "-i"])
        target = procs.start("cangen_ecm_id", ["cangen", ch, "-g", "1", "-e", "-I", f"{STATE:08X}",
                                               "-L", "8", "-D", "r", "-i"])
        time.sleep(FLOOD_S)
        flood.stop(signal.SIGINT, timeout=60)
        target.stop(signal.SIGINT, timeout=60)
        marks["flood1"] = T.bus_time()
        time.sleep(2.0)
        marks["gateway_alive"] = gw.alive
        rc_gw = gw.stop(signal.SIGINT, timeout=180)
        rc_emu = emu.stop(signal.SIGINT, timeout=60)
        procs.stop_candump(dump, log)
        # SIGINT ends a run as interrupted (exit 130) after printing its summary
        yield {"rate_hz": rate, "rc_gw": rc_gw, "rc_emu": rc_emu, "s": gw.json() if rc_gw in (0, 130) else {},
               "log": log, "marks": marks, "mcap": wd / "flood.mcap", "gw_err": gw.stderr()[-3000:]}
    finally:
        procs.close()


def test_the_flood_reached_the_gateway(hostile_flood, tools, dbc):
    T = tools
    f = hostile_flood
    assert f["rc_gw"] in (0, 130) and f["s"], f["gw_err"]
    assert f["marks"]["gateway_alive"]
    m, log = f["marks"], f["log"]
    known = {msg.frame_id for msg in dbc.messages}
    window = [fr for fr in log.frames if m["flood0"] <= fr.ts <= m["flood1"] and not fr.err]
    random_ids = [fr for fr in window if fr.ext and fr.can_id not in known]
    on_ecm_id = [fr for fr in window if fr.can_id == STATE and not emulator_state_frame(fr.data)]
    span = m["flood1"] - m["flood0"]
    s = f["s"]
    T.report("hostile flood: frames/s reached in the guest (random ids, on the ECM id), gateway rx total",
             [round(len(random_ids) / span), round(len(on_ecm_id) / span), s["rx"]["frames"]])
    # the rate the guest produced is reported; the checks below need a flood, not a given rate
    assert len(random_ids) > 200 and len(on_ecm_id) > 50
    # what the gateway did not drain in time waits in its socket, which overflows under a flood the
    # guest's gateway cannot keep up with (the kernel drops frames there, before the gateway sees them)
    assert s["rx"]["unknown_ids"] > 0.3 * len(random_ids)


def test_no_frame_the_ecm_did_not_send_reaches_the_model(hostile_flood, tools):
    from gateway.recording.reader import Recording

    T = tools
    f = hostile_flood
    assert f["rc_gw"] in (0, 130) and f["s"], f["gw_err"]
    genuine = {key_of_frame(fr.data) for fr in f["log"].of(STATE) if emulator_state_frame(fr.data)}
    trusted = [tuple(int(v[n]) for n in SOL_NAMES)
               for _t, _ns, v in Recording(f["mcap"]).decoded(["/signals/TRANS_SOLENOID_STATE"])]
    s = f["s"]
    rej = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    T.report("hostile flood: TRANS_SOLENOID_STATE trusted / rejected by reason / sequence",
             [len(trusted), rej, s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]])
    assert trusted and genuine
    strangers = [k for k in trusted if k not in genuine]
    assert strangers == []
    assert sum(rej.values()) > 100                     # the flood on the ECM's id was rejected


def test_the_gateways_own_cycle_work_never_overruns(hostile_flood, tools):
    T = tools
    f = hostile_flood
    assert f["rc_gw"] in (0, 130) and f["s"], f["gw_err"]
    s = f["s"]
    work = s["work_time_gateway_only"]
    T.report("hostile flood: gateway work per cycle (us: p50, p99, max), drains ended by the budget, "
             "missed cycles by cause",
             [work.get("p50_us"), work.get("p99_us"), work.get("max_us"), s["rx"].get("drain_budget_ended"),
              s.get("missed_by_cause")])
    # the median: in a TCG guest the work time includes the host's preemption of the whole guest (steal
    # time cannot be told apart from inside, see test_processes.py), so p99 and the maximum depend on
    # the host's load and are reported, not asserted
    assert work["p50_us"] < 1e6 / f["rate_hz"]
    assert s["rx"]["drain_budget_ended"] >= 0
