"""Gateway and ECM emulator as separate processes on SocketCAN, with candump as an independent listener.

One session (module fixture), then the tests read its results:

1. ``candump -L -d -r 8388608 vcan0,0:0,#FFFFFFFF`` starts (every data and error frame, kernel
   timestamps);
2. ``loaderhil emulate-ecm --interface socketcan --channel vcan0 --json --rate-hz 100 --strategy sleep``
   starts (conftest.Procs.emulator) at nice 19; the session waits until candump has seen its
   TRANS_SOLENOID_STATE frames, then measures the guest's pace again with both vCPUs busy
   (``Pace.measure(loaded=True)``);
3. ``loaderhil run --interface socketcan --channel vcan0 --strategy sleep --rate-hz R --scenario S
   --log run.mcap --json`` plays a short scenario of operator events (manual mode, lever F, one
   upshift, lever R at speed) and stops by itself after the scenario's duration (``--duration``
   defaults to it); once its frames are on the bus, the emulator goes to SCHED_FIFO 40;
4. the emulator is stopped with SIGINT (exit 130), then candump (after an end marker,
   ``Procs.stop_candump``).

Everything is asserted from what crossed the bus (candump, decoded with dbc/loaderhil.dbc by
cantools), the gateway's JSON summary and MCAP recording, and the emulator's JSON summary.

Rate R: 100 Hz, 50 Hz or 25 Hz by the slower of the module's ``pace`` and the loaded one taken just
before the gateway starts (``Pace.gateway_rate_hz``).  On a host busy with two CPU-bound loops the
module's pace (one vCPU busy) said 1.4-2.3 while the gateway, at the 100 or 50 Hz that gave, ran
only 34-45 % of its deadlines.  The emulator stays at 100 Hz: its 10 ms messages at 20 ms would never
synchronise the gateway's sequence check (a chain frame later than one DBC cycle after the previous
is not consecutive, gateway/sequence.py), so a slow ECM is a stall the gateway counts, not a rate.
Measured in the 1-vCPU TCG guest (16 s runs,
emulator at nice 0, SCHED_FIFO, --log): a gateway cycle on SocketCAN costs 1.6-3 ms of the guest's
CPU; at 200 Hz 329 of 2672 cycles were missed and the emulator, starved, went silent for up to 1.3 s
(19 ECM watchdog timeouts).  The emulator runs at 100 Hz with ``--strategy sleep`` and SCHED_FIFO 40,
and the guest has two vCPUs (conftest.py): at its former 1 kHz hybrid loop, SCHED_OTHER beside the
SCHED_FIFO gateway on one vCPU, it sent 465 of 800 solenoid frames in a quiet guest and 2 of 800 on a
busy host; on one vCPU of an overloaded host, whichever of the two ran at the higher priority starved
the other (the gateway silenced the ECM for 6 s; or the ECM, above it, left the gateway 260 of 800
cycles, its speed frames went stale and the ECM rightly fell back to neutral).

The counts are judged against what the senders report and what crossed the bus, never against a
nominal rate: the gateway must have received every ECM frame candump saw while its loop ran, and sent
each message once per period of its own executed cycles.  Nothing here asserts latency.
"""
from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

DURATION_S = 8.0
EVENTS = [(0.0, "mode_manual"), (0.0, "lever_N"), (0.5, "lever_F"), (2.5, "upshift"), (4.0, "lever_R")]
ACCEL = ([0.0, 0.5, 1.0], [0.0, 0.0, 60.0])

# The schedule's period of each message on the bus, relative to its GenMsgCycleTime
# (conftest.grid_period).  Measured in the TCG guest (see docs/vcan-vm.md, "The vcan suite"): single
# periods spread (p10/p90 about -30/+40 % for the 10 ms frames, 5 and 16 ms in a guest that delayed one
# cycle in five) and stalls of the guest give gaps of 100-250 ms; the schedule's period is what the
# sender controls.  25 % keeps the check meaningful (a message sent every other cycle is +100 %, and
# spans two slots) with margin for a loaded guest.
PERIOD_TOLERANCE = 0.25


@dataclass
class Session:
    workdir: Path
    rc_gateway: int
    rc_emulator: int
    rc_candump: int
    summary: dict
    emu: dict
    log: object                  # conftest.CanLog
    mcap: Path
    gateway_wall_s: float
    emulator_start_s: float
    rate_hz: int
    pace: object                 # conftest.Pace: the slower of the module's and the one before the gateway
    notes: dict = field(default_factory=dict)


@pytest.fixture(scope="module")
def session(tmp_path_factory, vcan_channel, tools, pace):
    T = tools
    wd = tmp_path_factory.mktemp("processes")
    scen = T.write_scenario(wd / "operator_events.toml", "vcan_operator_events", DURATION_S, ACCEL, EVENTS)
    procs = T.Procs(wd, vcan_channel)
    try:
        dump = procs.candump()
        log = T.CanLog(dump.out_path)
        t0 = time.monotonic()
        # 100 Hz, sleep (conftest.Procs.emulator); nice 19 while the gateway starts (with the emulator
        # favoured from the start, the gateway's start-up took 84-115 s instead of 20-26 s), then
        # SCHED_FIFO 40 once the gateway's loop runs
        emu = procs.emulator(realtime=False)
        log.wait_for(T.TRANS_SOLENOID_STATE, n=5, timeout=pace.timeout(120),
                     what="the emulator's TRANS_SOLENOID_STATE", proc=emu)
        emulator_start_s = time.monotonic() - t0
        # the guest's speed now, with both vCPUs busy as they are while the gateway runs (the module's
        # pace, one vCPU busy minutes earlier, found 1.4-2.3 on a busy host while the gateway then ran
        # 34-45 % of its deadlines at the rate that gave): the lower of the two rates
        now = T.Pace.measure(loaded=True)
        T.report("processes: pace before the gateway", now.describe())
        gw_pace = now if now.gateway_rate_hz < pace.gateway_rate_hz else pace
        rate = gw_pace.gateway_rate_hz
        t1 = time.monotonic()
        gw = procs.gateway("--rate-hz", str(rate), "--scenario", str(scen), "--log", str(wd / "run.mcap"))
        t_gw, t_end = T.bus_time(), time.monotonic() + gw_pace.timeout(240)
        while gw.alive and not [f for f in log.refresh().of(T.EEC1) if f.ts >= t_gw]:
            if time.monotonic() > t_end:
                pytest.fail(f"no EEC1 from the gateway within {gw_pace.timeout(240):.0f} s", pytrace=False)
            time.sleep(0.2)
        emu.scheduling = emu.realtime()      # the gateway's loop runs: the stand-in ECM first now
        rc_gw = gw.wait(timeout=gw_pace.timeout(DURATION_S + 240))
        gateway_wall_s = time.monotonic() - t1
        time.sleep(0.5)                      # a few more ECM frames after the gateway stopped
        rc_emu = emu.stop(signal.SIGINT, timeout=gw_pace.timeout(60))
        rc_dump = procs.stop_candump(dump, log, timeout=gw_pace.timeout(180))
        sess = Session(wd, rc_gw, rc_emu, rc_dump, gw.json() if rc_gw == 0 else {},
                       emu.json() if rc_emu == 130 else {}, log, wd / "run.mcap", gateway_wall_s,
                       emulator_start_s, rate, gw_pace)
        sess.notes["gateway_stderr"] = gw.stderr()[-3000:]
        sess.notes["emulator_stderr"] = emu.stderr()[-3000:]
        sess.notes["emulator_scheduling"] = emu.scheduling
        if rc_gw == 0:
            T.report("processes: gateway watchdog", sess.summary["watchdog"])
            T.report("processes: gateway rate / cycles / missed / skipped", [rate] + [sess.summary[k] for k in (
                "cycles", "missed_cycles", "skipped_deadlines")])
            T.report("processes: gateway socket", T.socket_figures(sess.summary))
        if sess.emu:
            T.report("processes: emulator timing", {"scheduling": emu.scheduling, **sess.emu["timing"]})
        T.report("processes: emulator up after (s)", round(emulator_start_s, 1))
        T.report("processes: gateway wall time (s), incl. start-up", round(gateway_wall_s, 1))
        yield sess
    finally:
        procs.close()


def _loop_window(log, T) -> tuple[float, float]:
    """Bus times within which the gateway's loop ran: from its first EEC1 (sent in its first cycle) to
    its last (sent in its last cycle).  Every frame that arrived in between was received: by a cycle's
    drain, or, when the last drain ended at its budget with frames still queued, after the loop
    (``rx.drained_at_stop``, gateway.loop.Gateway._after_loop)."""
    eec1 = log.of(T.EEC1)
    assert len(eec1) >= 3, "the gateway sent (almost) no EEC1"
    return eec1[0].ts, eec1[-1].ts


def test_exit_statuses(session):
    """The gateway ends by --duration (0); the emulator and candump are stopped with SIGINT (130, as
    every loaderhil command stopped by Ctrl-C; candump 0)."""
    assert session.rc_gateway == 0, session.notes["gateway_stderr"]
    assert session.rc_emulator == 130, session.notes["emulator_stderr"]
    assert session.emu["interrupted_by"] == "SIGINT"
    assert session.rc_candump == 0
    s = session.summary
    n = int(DURATION_S * session.rate_hz)
    # --duration: the loop ran over its whole deadline grid (executed + skipped-ahead deadlines)
    assert s["cycles"] + s["skipped_deadlines"] == n
    # liveness, scaled to the guest's measured speed (not latency)
    assert s["cycles"] >= 0.5 * n / session.pace.slowness, s["missed_by_cause"]
    assert session.emu["ticks"] > 0 and session.emu["send_errors"] == {}
    t = session.emu["timing"]
    assert (t["rate_hz"], t["strategy"]) == (100.0, "sleep")


def test_gears_follow_the_operator_events(session, tools):
    T = tools
    s, emu = session.summary, session.emu
    assert T.non_neutral(s["gear_sequence"]) == ["1F", "2F", "2R"], s["gear_changes"]
    # causality on the scenario clock: each gear after the event that asked for it
    first = {}
    for t, g in s["gear_changes"]:
        first.setdefault(g, t)
    assert 0.5 <= first["1F"] < first["2F"] < first["2R"]
    assert first["2F"] >= 2.5 and first["2R"] >= 4.0
    # the ECM decided them: its own history and what it reported in ETC2 (selected == current)
    assert T.non_neutral([g for _, g in emu["selected_gears"]]) == ["1F", "2F", "2R"]
    rep = []
    for _, sel, cur in s["ecm_reported_gears"]:
        if sel == cur and sel != 0 and (not rep or rep[-1] != sel):
            rep.append(sel)
    assert rep == [1, 2, -2]
    assert emu["shifts"] >= 3 and emu["refused_downshifts"] == 0


def test_frames_exchanged_both_ways(session, tools, dbc):
    """Every ECM frame on the bus while the gateway's loop ran was received by it (accepted or counted
    as rejected) or counted as dropped by the kernel at its full socket (``rx.socket_drops``), and the
    gateway sent each message once per period of the cycles it executed.

    Judged against what was actually sent (candump's capture, the senders' own counts), not against a
    nominal rate: a busy guest sends fewer frames, a gateway that loses frames still fails."""
    T = tools
    s, emu, log = session.summary, session.emu, session.log
    rx, tx = s["rx"], s["tx"]
    w0, w1 = _loop_window(log, T)
    got, on_bus = {}, {}
    for cid in T.ECM_TX:
        name = dbc.get_message_by_frame_id(cid).name
        on_bus[name] = len([f for f in log.of(cid) if w0 <= f.ts <= w1])
        # every received frame is applied (ok), rejected, a synchronising frame of the sequence (sync), a
        # held frame that was never confirmed (unconfirmed), or the one frame still held at the end
        seq = rx.get("sequence", {}).get(name, {})
        got[name] = rx["ok"][name] + sum(rx["rejected"][name].values()) + seq.get("sync", 0) \
            + seq.get("unconfirmed", 0)
    T.report("processes: ECM frames on the bus while the loop ran / received by the gateway", [on_bus, got])
    # a frame the kernel dropped at the gateway's full socket is counted (SO_MEMINFO), never silent
    drops = rx["socket_drops"]
    assert drops is not None, "the gateway could not read its socket's drop counter"
    short = 0
    for name, n in on_bus.items():
        held_at_end = 1 if "held" in rx.get("sequence", {}).get(name, {}) else 0
        short += max(0, n - got[name] - held_at_end)
        assert got[name] <= len(log.of(dbc.get_message_by_name(name).frame_id)), (name, on_bus, got)
    assert short <= drops, (on_bus, got, drops)
    # the emulator really ran (liveness, scaled): a tenth of the nominal solenoid frames at least
    loop_s = w1 - w0
    assert on_bus["TRANS_SOLENOID_STATE"] >= 0.1 * loop_s * 100 / session.pace.slowness, on_bus
    # the gateway's sends, per the deadlines of its run (gateway/tx.py: a message is due on its own
    # grid; a deadline the loop skipped ahead sends nothing, a message due then goes in the next cycle)
    cycles = s["cycles"]
    per_cycle_ms = 1000.0 / session.rate_hz
    sent = {}
    for name in ("EEC1", "ETC1", "EEC2", "CCVS1", "OPERATOR_CONTROLS", "GATEWAY_STATUS"):
        period = T.sender_period_ms(dbc.get_message_by_name(name).cycle_time, session.rate_hz)
        grid = (cycles + s["skipped_deadlines"]) * per_cycle_ms / period
        sent[name] = tx["by_message"][name]["sent"]
        assert tx["by_message"][name]["failed"] == 0
        if period <= per_cycle_ms:               # due at every deadline: sent in every executed cycle
            assert cycles - 1 <= sent[name] <= cycles, (name, sent[name], cycles)
        else:                                    # a skipped due deadline: sent in the next cycle, and
            # never twice in one: at most once per executed cycle when the loop ran fewer than its grid
            due = min(grid, cycles)
            assert 0.75 * due - 2 <= sent[name] <= due + 2, (name, sent[name], grid, cycles,
                                                              s["skipped_deadlines"])
    assert sent["EEC1"] == sent["ETC1"]
    assert tx["failed"] == 0 and tx["errors"] == {}
    assert rx["unknown_ids"] == 0 and rx["error_frames"] == 0 and rx["recv_errors"] == {}
    # the emulator read the gateway's speed frames and operator controls, and none was bad
    read = sum(tx["by_message"][m]["sent"] for m in ("EEC1", "ETC1", "EEC2", "OPERATOR_CONTROLS"))
    assert emu["rx_frames"] >= 0.9 * read and emu["rx_bad"] == 0
    assert s["solenoid_to_model"]["n"] > 0


def test_no_valid_frame_rejected(session, tools):
    """Rejections are allowed only where the gateway's own socket lost frames (kernel rx-queue overflow).

    candump's capture shows the emulator's counter sequences are gap-free; a gap in the sequence the
    gateway *received* (MCAP rx frames) can only be a frame the kernel dropped at the gateway's
    socket, and the frame after it is then rightly rejected as counter_skip.  See
    test_no_stale_frames_from_before_the_loop for why that happens at start-up.
    """
    from gateway.recording.reader import Recording  # noqa: PLC0415

    T = tools
    s = session.summary
    for cid in T.CHECKSUMMED:
        seq = [f.data[7] & 0x0F for f in session.log.of(cid)]
        gaps = [i for i in range(1, len(seq)) if (seq[i] - seq[i - 1]) & 0x0F != 1]
        assert gaps == [], f"{cid:#x}: the emulator's counter sequence on the bus has gaps at {gaps[:10]}"
    rec = Recording(session.mcap)
    gw_gaps = {}
    for cid in T.CHECKSUMMED:
        seq = [f.data[7] & 0x0F for f in rec.frames(direction="rx") if f.arbitration_id == cid]
        gw_gaps[cid] = sum(1 for a, b in zip(seq, seq[1:]) if (b - a) & 0x0F != 1)
    rejected = s["rx"]["rejected"]
    T.report("processes: rejected by the gateway", rejected)
    T.report("processes: counter gaps in what the gateway's socket delivered",
             {f"{k:#x}": v for k, v in gw_gaps.items()})
    for name, cid in (("TRANS_SOLENOID_STATE", T.TRANS_SOLENOID_STATE),
                      ("TRANS_SOLENOID_CURRENT", T.TRANS_SOLENOID_CURRENT)):
        r = rejected[name]
        assert set(r) <= {"counter_skip"}, r
        assert r.get("counter_skip", 0) <= gw_gaps[cid], (name, r, gw_gaps)
    assert rejected["ETC2"] == {}
    assert s["rx"]["cab_rejected"] == {}


def test_no_stale_frames_from_before_the_loop(session):
    from gateway.recording.reader import Recording  # noqa: PLC0415

    rec = Recording(session.mcap)
    start = [e["log_time_ns"] for e in rec.events("start")][0]
    first_rx = min(f.log_time_ns for f in rec.frames(direction="rx"))
    # one loop period of slack: a frame may arrive just before t0
    assert first_rx >= start - 1e9 / session.rate_hz, \
        f"first frame processed is {(start - first_rx) / 1e9:.2f} s older than the loop"


def test_recording_matches_the_summary(session):
    from gateway.recording.reader import Recording  # noqa: PLC0415

    s = session.summary
    rec = Recording(session.mcap)
    assert not rec.truncated and rec.read_errors == []
    assert sum(1 for _ in rec.frames(direction="tx")) == s["tx"]["sent"]
    assert sum(1 for _ in rec.frames(direction="rx")) == s["rx"]["frames"]
    assert len(rec.signals("TRANS_SOLENOID_STATE")["log_time_ns"]) == s["rx"]["ok"]["TRANS_SOLENOID_STATE"]
    gears = set(int(g) for g in rec.state()["gear"])
    assert {1, 2, -2} <= gears


def test_candump_every_frame_decodes_in_range(session, tools, dbc):
    T = tools
    log = session.log
    assert log.drops == 0
    known = {m.frame_id for m in dbc.messages}
    # the gateway's and the emulator's J1939 nodes: address claims (PF 0xEE), answers (ACK 0xE8), requests
    # (0xEA, at start also from the null address), transport (0xEB/0xEC) and the emulator's DM1/DM2
    nm = [f for f in log.frames if f.ext and not f.err and not f.fd
          and ((f.can_id >> 16) & 0xFF in (0xE8, 0xEA, 0xEB, 0xEC, 0xEE)
               or (f.can_id >> 8) & 0xFFFF in (0xFECA, 0xFECB))]
    T.report("processes: J1939 network management frames on the bus", sorted({f"{f.can_id:08X}" for f in nm}))
    frames = [f for f in log.frames if f not in nm]
    strangers = sorted({f.can_id for f in frames if f.can_id not in known or not f.ext or f.err or f.fd})
    assert strangers == [], [hex(x) for x in strangers]
    bad = []
    for f in frames:
        _, _, oor = T.decode_in_range(dbc, f)
        bad += oor
        if f.can_id in T.CHECKSUMMED and not T.checksum_ok(f.can_id, f.data):
            bad.append(f"{f.can_id:#x} bad checksum {f.data.hex()}")
    assert bad == [], bad[:20]
    assert len(log.frames) > 1000


def test_candump_saw_every_frame_the_gateway_sent(session, tools, dbc):
    T = tools
    by = session.summary["tx"]["by_message"]
    counts = {dbc.get_message_by_frame_id(cid).name: len(session.log.of(cid)) for cid in T.GATEWAY_TX}
    assert counts == {name: by[name]["sent"] for name in counts}
    # and the emulator's: everything it sent while candump ran (candump started first, stopped last)
    sent = session.emu["sent"]
    counts = {dbc.get_message_by_frame_id(cid).name: len(session.log.of(cid)) for cid in T.ECM_TX}
    assert counts == sent


def test_candump_cycle_times_match_the_dbc(session, tools, dbc):
    """Each message's period on the bus is the period its sender schedules: the DBC cycle time (or the
    gateway's loop period, if longer: 50 Hz in a slow guest).

    Judged on the period of the schedule the frames were sent on (conftest.grid_period): a late frame
    or a skipped slot is the guest's load, which the senders count themselves; the schedule's period
    is what the sender controls (25 % tolerance).  At least half the periods must span one slot: a
    message sent at twice its period has almost none."""
    T = tools
    stats, bad = {}, []
    t0, t1 = _loop_window(session.log, T)               # while the gateway's loop ran
    for cid in T.GATEWAY_TX + T.ECM_TX:
        msg = dbc.get_message_by_frame_id(cid)
        expect = T.sender_period_ms(msg.cycle_time, session.rate_hz if cid in T.GATEWAY_TX else None)
        frames = [f for f in session.log.of(cid) if t0 <= f.ts <= t1]
        st = {**T.period_stats(frames), **T.grid_period(frames, expect), "dbc_ms": msg.cycle_time,
              "expect_ms": expect}
        stats[msg.name] = st
        if (st["one_slot_share"] < 0.5 or st["grid_period_ms"] is None
                or abs(st["grid_period_ms"] - expect) > PERIOD_TOLERANCE * expect):
            bad.append((msg.name, st))
    T.report("processes: candump cycle times per message", stats)
    assert bad == []


def test_decoded_values_carry_the_scenario(session, tools, dbc):
    """What the DBC decodes from candump's capture is what the scenario and the model did."""
    T = tools
    log = session.log

    def values(cid, sig):
        return [T.decode_in_range(dbc, f)[1][sig] for f in log.of(cid)]

    assert max(values(T.EEC2, "AccelPedalPos1")) == pytest.approx(60.0)
    assert T.dedupe(values(T.OPERATOR_CONTROLS, "DirectionLever")) == [0, 1, 2]
    assert T.dedupe(values(T.OPERATOR_CONTROLS, "UpshiftButton")) == [0, 1, 0]
    assert set(values(T.OPERATOR_CONTROLS, "ShiftMode")) == {0}
    assert max(values(T.ETC1, "TransOutputShaftSpeed")) > 100.0
    assert max(values(T.EEC1, "EngSpeed")) > 1000.0
    assert T.non_neutral(values(T.GATEWAY_STATUS, "ModelGear")) == [1, 2, -2]
    counters = values(T.GATEWAY_STATUS, "StatusCounter")
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    assert T.non_neutral(values(T.ETC2, "TransCurrentGear")) == [1, 2, -2]
