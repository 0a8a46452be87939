"""cangen floods and injected error frames during a gateway run: the gateway keeps running, counts what it
rejected, and the model never sees those frames.

Session: candump (data + error frames), ``loaderhil run --rate-hz 100 --scenario --log`` (lever F,
40 % accelerator: the machine drives in 1F throughout, no shift is asked for; 50 Hz in a guest ``pace``
finds more than 2x slower than quiet), then ``loaderhil emulate-ecm`` (100 Hz, SCHED_FIFO 40: see
conftest.py; the gateway holds its fail-safe until the ECM speaks).  Once the ECM
reports 1F, while the gateway runs:

1. ``cangen vcan0 -g 1 -m -I r -L r -D r -n 1500``: random standard and extended identifiers, RTR
   and CAN FD frames, random lengths and payloads;
2. ``cangen vcan0 -g 1 -e -I 0CFF1003 -L r -D r -n 300`` and the same with ``-L 8``: random
   payloads and lengths under the ECM's TRANS_SOLENOID_STATE identifier;
3. ``cansend`` of 7 error frames (5 controller problems, 1 bus-off, 1 restarted);
4. driving on until the gateway's GATEWAY_STATUS says "running" with the model in 1F again (the
   flood's frames under the watched identifier may have tripped its watchdog; it must recover once
   the genuine ECM frames flow), then one more second, then SIGINT to the gateway and the emulator
   (both exit 130).

The expected counters are computed from candump's capture, independently of the gateway's code
(the checksum is written out again from dbc/README.md in conftest.py), less what the kernel dropped at
the gateway's socket when a starved guest stalled its loop (``rx.socket_drops``, which it reports).
"""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

pytestmark = pytest.mark.vcan

SCENARIO_S = 300.0             # longer than the session: the gateway is stopped with SIGINT after the flood
N_MIX = 1500
N_TARGET = 300
ERROR_FRAMES = ["20000004#0004000000000000"] * 5 + ["20000040#0000000000000000", "20000100#0000000000000000"]
N_ERR_BUSOFF = 1
FAILSAFE = (0, 0, 0, 0, 0, 0)


def _is_emulator_state_frame(data: bytes) -> bool:
    """The emulator's TRANS_SOLENOID_STATE: 8 bytes, the reserved bits 14..55 all ones as dbc/README.md
    says (all zeros before the emulator followed it; a random payload: p = 2^-42 for either)."""
    return len(data) == 8 and ((data[1] & 0xC0 == 0xC0 and data[2:7] == b"\xff" * 5)
                               or (data[1] & 0xC0 == 0 and data[2:7] == bytes(5)))


#: J1939 network management PDU formats: ACK (0xE8), request (0xEA), TP (0xEB, 0xEC), address claim (0xEE)
J1939_NM_PF = (0xE8, 0xEA, 0xEB, 0xEC, 0xEE)
#: the diagnosis the emulator's J1939 node broadcasts: DM1 (0xFECA) and DM2 (0xFECB)
J1939_DM_PGN = (0xFECA, 0xFECB)


def _own_j1939_frame(f, own: set[int]) -> bool:
    """A frame of the project's own J1939 nodes: network management or DM1/DM2 from an address they
    claimed, or a Request for Address Claimed from the null address (0xFE) that a node sends at start."""
    if not f.ext or f.fd:
        return False
    sa = f.can_id & 0xFF
    return (_pf(f) in J1939_NM_PF and sa in own) or ((f.can_id >> 8) & 0xFFFF in J1939_DM_PGN and sa in own) \
        or (_pf(f) == 0xEA and sa == 0xFE)


def _pf(f) -> int:
    return (f.can_id >> 16) & 0xFF if f.ext else -1


def _own_j1939(log, before: float) -> set[int]:
    """The source addresses the gateway's and the emulator's J1939 nodes claimed (their address claims,
    PGN 0xEE00, before the flood)."""
    return {f.can_id & 0xFF for f in log.frames if f.ts < before and not f.err and _pf(f) == 0xEE}


def _solenoids(data: bytes) -> tuple[int, ...]:
    w = data[0] | data[1] << 8
    return tuple((w >> (2 * i)) & 0x3 for i in range(6))


def _run(argv, timeout=180):
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, (argv, r.returncode, r.stderr)
    return r


@pytest.fixture(scope="module")
def flood(tmp_path_factory, vcan_channel, tools, dbc, pace):
    T = tools
    rate = pace.gateway_rate_hz
    ch = vcan_channel
    wd = tmp_path_factory.mktemp("flood")
    procs = T.Procs(wd, ch)
    marks = {}
    try:
        ds = T.start_driving_in_1f(procs, wd, "vcan_flood_drive_1f", SCENARIO_S, rate, pace)
        dump, log, gw, emu, t_gw = ds.dump, ds.log, ds.gateway, ds.emulator, ds.t_gateway
        # wait for 1F (the ECM's ETC2), then a little driving
        t_end = time.monotonic() + pace.timeout(60)
        while not any(T.decode_in_range(dbc, f)[1]["TransCurrentGear"] == 1
                      for f in log.refresh().of(T.ETC2) if f.ts >= t_gw):
            assert time.monotonic() < t_end and gw.alive, "no 1F from the ECM"
            time.sleep(0.2)
        time.sleep(1.0)
        marks["flood0"] = T.bus_time()
        t = time.monotonic()
        _run(["cangen", ch, "-g", "1", "-m", "-I", "r", "-L", "r", "-D", "r", "-n", str(N_MIX)])
        marks["mix_s"] = time.monotonic() - t
        marks["mix_end"] = T.bus_time()
        _run(["cangen", ch, "-g", "1", "-e", "-I", f"{T.TRANS_SOLENOID_STATE:08X}", "-L", "r", "-D", "r",
              "-n", str(N_TARGET)])
        _run(["cangen", ch, "-g", "1", "-e", "-I", f"{T.TRANS_SOLENOID_STATE:08X}", "-L", "8", "-D", "r",
              "-n", str(N_TARGET)])
        marks["target_end"] = T.bus_time()
        for fr in ERROR_FRAMES:
            _run(["cansend", ch, fr])
            time.sleep(0.05)
        marks["flood1"] = T.bus_time()
        # running on after the flood: until the gateway says "running" (GATEWAY_STATUS.GatewayState 1)
        # with the model in 1F (ModelGear 1) in a status frame sent at least 0.5 s after the flood,
        # then one more second
        t_end = time.monotonic() + pace.timeout(60)
        while True:
            marks["running_after"] = [f.ts for f in log.refresh().of(T.GATEWAY_STATUS)
                                      if f.ts > marks["flood1"] + 0.5
                                      and T.decode_in_range(dbc, f)[1]["GatewayState"] == 1
                                      and T.decode_in_range(dbc, f)[1]["ModelGear"] == 1][:1]
            if marks["running_after"] or time.monotonic() > t_end or not gw.alive:
                break
            time.sleep(0.2)
        time.sleep(1.0)
        marks["gateway_alive_after_flood"] = gw.alive
        rc_gw = gw.stop(signal.SIGINT, timeout=pace.timeout(120))
        rc_emu = emu.stop(signal.SIGINT, timeout=pace.timeout(60))
        procs.stop_candump(dump, log, timeout=pace.timeout(180))
        s = gw.json() if rc_gw == 130 else {}
        emu_s = emu.json() if rc_emu == 130 else {}
        if emu_s:
            T.report("flood: emulator timing", {"scheduling": emu.scheduling, **emu_s["timing"]})
        yield {"rc_gw": rc_gw, "rc_emu": rc_emu, "s": s, "emu": emu_s, "log": log, "marks": marks,
               "mcap": wd / "flood.mcap", "gw_err": gw.stderr()[-3000:], "rate": rate, "pace": pace}
    finally:
        procs.close()


def _window(frames, marks):
    return [f for f in frames if marks["flood0"] <= f.ts <= marks["flood1"]]


def _strangers(T, dbc, log, marks):
    """Frames of no DBC message: cangen's, without the network management of the project's own J1939
    nodes (claims at start, answers to cangen frames that happened to be requests to them)."""
    known = {m.frame_id for m in dbc.messages}
    own = _own_j1939(log, marks["flood0"])
    return [f for f in log.frames if not f.err and not (f.ext and f.can_id in known)
            and not _own_j1939_frame(f, own)]


def _ambiguous(log, marks):
    """Frames that the filter above took for our J1939 nodes' and that may be cangen's after all: in the
    random mix's window, with a payload no frame of ours had before the flood.  A random identifier has
    a J1939 network-management PDU format and one of our source addresses about once in 4,000 extended
    frames, and is then filtered out with ours (the likely cause of a quiet fresh clone's 1499 of 1500).
    The same frames in the window with a payload of ours seen before (a claim, a DM1) are ours: strict."""
    own = _own_j1939(log, marks["flood0"])
    ours = {(f.can_id, f.data) for f in log.frames if f.ts < marks["flood0"] and _own_j1939_frame(f, own)}
    return [f for f in log.frames if marks["flood0"] <= f.ts <= marks["mix_end"] and not f.err
            and _own_j1939_frame(f, own) and (f.can_id, f.data) not in ours]


def _targeted(T, log):
    return [f for f in log.of(T.TRANS_SOLENOID_STATE) if not _is_emulator_state_frame(f.data)]


def test_gateway_keeps_running_through_the_flood(flood, tools):
    T = tools
    s, log, m, pace = flood["s"], flood["log"], flood["marks"], flood["pace"]
    assert flood["rc_gw"] == 130, flood["gw_err"]         # stopped with SIGINT: 130, summary printed
    assert s["interrupted_by"] == "SIGINT"
    assert flood["rc_emu"] == 130 and flood["emu"]["interrupted_by"] == "SIGINT"
    assert m["gateway_alive_after_flood"]
    assert s["cycles"] > 0
    assert s["rx"]["recv_errors"] == {} and s["tx"]["failed"] == 0
    # the gateway said "running", in 1F, after the flood (kept running, or recovered on the genuine frames)
    assert m["running_after"], f"no GATEWAY_STATUS 'running' in 1F after the flood; watchdog {s['watchdog']}"
    # and at the end it was still running, unless the ECM fell silent right before the stop (its
    # frames are on the bus: then HOLD is the watchdog doing its job)
    ecm = [f for f in log.of(T.TRANS_SOLENOID_STATE) if _is_emulator_state_frame(f.data)]
    last_eec1 = log.of(T.EEC1)[-1].ts
    last_ecm = max((f.ts for f in ecm if f.ts <= last_eec1), default=0.0)
    silent_at_end_ms = (last_eec1 - last_ecm) * 1000
    T.report("flood: gateway watchdog; ECM silence before the stop (ms)", [s["watchdog"], round(silent_at_end_ms, 1)])
    if s["watchdog"]["state"] != "running":
        assert silent_at_end_ms >= 0.8 * s["watchdog"]["timeout_ms"], (s["watchdog"], silent_at_end_ms)
    # the speed frames kept coming during the flood and after it (liveness, scaled to the guest's
    # measured speed)
    eec1 = [f.ts for f in log.of(T.EEC1)]
    during = [t for t in eec1 if m["flood0"] <= t <= m["flood1"]]
    gaps = [b - a for a, b in zip(during, during[1:])]
    assert len(during) >= 0.3 * (m["flood1"] - m["flood0"]) * flood["rate"] / pace.slowness
    assert max(gaps) < 1.0 * pace.slowness
    assert any(t > m["flood1"] + 0.5 for t in eec1)
    # the emulator's period during the flood is reported (its frames reach the model: checked below)
    T.report("flood: emulator TRANS_SOLENOID_STATE period during the flood",
             T.period_stats([f for f in ecm if m["flood0"] <= f.ts <= m["flood1"]]))
    T.report("flood: cangen -m 1500 frames took (s)", round(m["mix_s"], 2))
    T.report("flood: EEC1 period during the flood", T.period_stats([f for f in log.of(T.EEC1)
                                                                     if m["flood0"] <= f.ts <= m["flood1"]]))
    T.report("flood: gateway rate / cycles / missed / skipped",
             [flood["rate"], s["cycles"], s["missed_cycles"], s["skipped_deadlines"]])


def test_random_identifiers_counted_as_unknown(flood, tools, dbc):
    T = tools
    s, log = flood["s"], flood["log"]
    assert log.drops == 0
    strangers = _strangers(T, dbc, log, flood["marks"])
    ambiguous = _ambiguous(log, flood["marks"])
    T.report("flood: cangen -m frames found / sent / look like our J1939 nodes' (not counted as cangen's)",
             [len(strangers), N_MIX, len(ambiguous)])
    # candump saw every frame cangen sent: all of them, but for the ones that look like ours
    assert N_MIX - len(ambiguous) <= len(strangers) <= N_MIX, [f"{f.can_id:08X}#{f.data.hex()}" for f in ambiguous]
    classic = [f for f in strangers if not f.fd]
    fd = [f for f in strangers if f.fd]
    kinds = {"std": sum(not f.ext for f in classic), "ext": sum(f.ext for f in classic),
             "rtr": sum(f.rtr for f in classic), "fd": len(fd)}
    T.report("flood: cangen -m frames by kind (classic std/ext, of them RTR; FD)", kinds)
    T.report("flood: gateway unknown_ids vs classic frames cangen sent", [s["rx"]["unknown_ids"], len(classic)])
    assert min(kinds.values()) > 0
    # the gateway counts every classic frame, and the FD ones where its socket takes CAN FD (fd_frames),
    # except what its J1939 node takes (a random frame that is network management addressed to it)
    delivered = len(classic) + (len(fd) if s["rx"].get("fd_frames") else 0)
    nm = sum(1 for f in strangers if _pf(f) in J1939_NM_PF)
    T.report("flood: gateway fd_frames / strangers that look like J1939 network management",
             [s["rx"].get("fd_frames"), nm])
    assert delivered - nm <= s["rx"]["unknown_ids"] <= delivered
    ids = {f"0x{f.can_id:X}" for f in strangers}
    assert set(s["rx"]["unknown_by_id"]) <= ids and len(s["rx"]["unknown_by_id"]) == min(20, len(ids))


def test_frames_under_the_solenoid_id_rejected(flood, tools):
    T = tools
    s, log = flood["s"], flood["log"]
    tgt = _targeted(T, log)
    assert len(tgt) == 2 * N_TARGET
    short = [f for f in tgt if len(f.data) != 8]
    bad_sum = [f for f in tgt if len(f.data) == 8 and not T.checksum_ok(f.can_id, f.data)]
    sum_ok = [f for f in tgt if len(f.data) == 8 and T.checksum_ok(f.can_id, f.data)]
    rej = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    T.report("flood: solenoid-id frames by independent check (wrong DLC, bad checksum, checksum ok)",
             [len(short), len(bad_sum), len(sum_ok)])
    T.report("flood: gateway rejections of TRANS_SOLENOID_STATE", rej)
    # frames the kernel dropped at the gateway's socket (its receive buffer full while a starved guest
    # stalled the loop) never reach the checks; the gateway reports how many (any identifier)
    sock = T.socket_figures(s)
    T.report("flood: gateway socket", sock)
    drops = sock["socket_drops"] or 0
    # these two checks come first and need no state: exact, but for the frames dropped at the socket
    # (a busy fresh clone: 163 short frames on the bus, 52 wrong_dlc, the loop 1280 of 3188 cycles late)
    wrong_dlc, bad_checksum = rej.get("wrong_dlc", 0), rej.get("bad_checksum", 0)
    assert wrong_dlc <= len(short) and bad_checksum <= len(bad_sum)
    missing = len(short) - wrong_dlc + len(bad_sum) - bad_checksum
    assert missing <= drops, (missing, sock)
    # a random frame with a good checksum is judged on its counter and ranges; it can also make the
    # emulator's next frame look like a skip (each costs at most two rejections)
    total = sum(rej.values())
    assert len(short) + len(bad_sum) - missing <= total <= len(short) + len(bad_sum) + 2 * len(sum_ok) + 4
    # the sequence checker's reasons for a good-checksum frame (gateway/sequence.py: a counter behind the
    # trusted one, a frame sooner than the producer's grid allows, a second sequence on the id)
    assert set(rej) <= {"wrong_dlc", "bad_checksum", "counter_skip", "counter_repeat", "out_of_range",
                        "counter_backward", "too_early", "duplicate_producer"}


def test_model_never_saw_the_flood(flood, tools):
    """Only the emulator's solenoid patterns reached the model (plus the fail-safe before the first frame)."""
    from gateway.recording.reader import Recording  # noqa: PLC0415

    T = tools
    s, log = flood["s"], flood["log"]
    # frames of the flood that would pass every check regardless of the counter (p ~ 1/1024 each):
    # those are valid frames by the protocol, so the model may rightly apply them
    legit = {_solenoids(f.data) for f in _targeted(T, log)
             if len(f.data) == 8 and T.checksum_ok(f.can_id, f.data) and max(_solenoids(f.data)) <= 1}
    T.report("flood: random solenoid-id frames that are valid by the protocol (ignoring the counter)", len(legit))
    # what the emulator itself sent: 1F (clutches 2 + 6) and, depending on when it started, neutral
    # (clutch 3 alone) and all released in between (the off-going clutch goes 20 ms before the on-coming)
    emulator = {_solenoids(f.data) for f in log.of(T.TRANS_SOLENOID_STATE) if _is_emulator_state_frame(f.data)}
    assert (0, 1, 0, 0, 0, 1) in emulator, emulator
    allowed = emulator | legit
    rec = Recording(flood["mcap"])
    sig = rec.signals("TRANS_SOLENOID_STATE")
    accepted = {tuple(int(sig[f"Solenoid{i}State"][k]) for i in range(1, 7)) for k in range(len(sig["log_time_ns"]))}
    assert accepted <= allowed, accepted - allowed
    st = rec.state()
    seen = {tuple(int(st[f"solenoid_{i}"][k]) for i in range(1, 7)) for k in range(len(st["log_time_ns"]))}
    assert seen <= allowed | {FAILSAFE}, seen - allowed
    if accepted <= emulator:
        # neutral in between is the fail-safe: a stalled emulator (one vCPU) trips the watchdog, and
        # while it holds, the flood's corrupt frames under the watched identifier restart the
        # recovery count (docs/gateway.md), so it recovers only after the flood
        assert T.non_neutral(s["gear_sequence"]) == ["1F"], s["gear_changes"]
        assert s["gear_sequence"][-1] == "1F"


def test_error_frames_counted_and_flagged(flood, tools, dbc):
    T = tools
    s, log, m = flood["s"], flood["log"], flood["marks"]
    errs = [f for f in log.frames if f.err]
    assert len(errs) == len(ERROR_FRAMES)                 # vcan delivered what cansend sent
    assert s["rx"]["error_frames"] == len(ERROR_FRAMES)
    assert s["rx"]["bus_off_frames"] == N_ERR_BUSOFF
    busoff_ts = [f.ts for f in errs if f.can_id & 0x40][0]
    status = [(f.ts, T.decode_in_range(dbc, f)[1]["GatewayFaultFlags"]) for f in log.of(T.GATEWAY_STATUS)]
    before = [fl for t, fl in status if t < m["flood0"]]
    restart_ts = [f.ts for f in errs if f.can_id & 0x100][0]
    after_restart = [fl for t, fl in status if t > restart_ts + 0.3]
    assert before and not any(fl & 0xE0 for fl in before)          # no error/unknown/bus-off flags before
    # bus off is flagged from the bus-off error frame until the CAN_ERR_RESTARTED one sent after it
    # (issue 9 item 6: the flag clears on restart); the status frames in between may be few in the guest
    assert busoff_ts < restart_ts
    assert after_restart and not any(fl & 0x80 for fl in after_restart)
    assert s["rx"].get("bus_restarts", 1) == 1 and not s["rx"].get("bus_off", False)
    assert any(fl & 0x20 for t, fl in status if t >= errs[0].ts)     # error frames since the last status
    assert any(fl & 0x40 for t, fl in status if m["flood0"] <= t)    # unknown identifiers
    assert any(fl & 0x04 for t, fl in status if m["flood0"] <= t)    # frames rejected
    T.report("flood: error frames sent / counted / bus-off counted",
             [len(ERROR_FRAMES), s["rx"]["error_frames"], s["rx"]["bus_off_frames"]])
