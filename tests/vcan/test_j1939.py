"""J1939 on real SocketCAN with the Linux kernel's own J1939 stack as the interop peer (issue 12 item 7).

In the vcan guest (the stock Debian kernel has ``can-j1939``; run-in-vm loads it; can-utils brings
``j1939acd``):

* ``j1939acd`` claims the gateway node's address 0x80 with a higher-priority NAME: loaderhil sees the
  claim, decodes the NAME and honours it (its arbitrary-address-capable node moves);
* a 100-byte message sent through a kernel J1939 socket (Python ``socket.CAN_J1939``) to loaderhil's
  0x80 is transferred by TP.CMDT (the kernel as originator, loaderhil as responder: CTS, EndOfMsgAck)
  and reassembled; one sent to global (TP.BAM) is reassembled too (a transfer that a J1939-21 timer ended,
  as our counts show, is sent again: the kernel's packets can come later than T1 on a starved guest);
* loaderhil's TP.BAM (a DM1 with four DTCs) is received and reassembled by a kernel J1939 socket;
* with ``loaderhil emulate-ecm`` as a separate process and ``loaderhil test`` running a campaign in
  real time: the address claims of all three nodes are in the recording, and a frozen output speed
  toward the emulator makes it send a multi-packet DM1 that the gateway decodes to SPN 191 FMI 2
  (the campaign's ``[[case.expect.dtc]]`` passes; ``/j1939/dm1`` holds it).

Behaviour only, never timing (the guest emulates time; conditions are polled with long deadlines).
"""
from __future__ import annotations

import shutil
import socket
import subprocess
import time
import xml.etree.ElementTree as ET

import can
import pytest
from node_driver import NodeDriver
from node_driver import wait_for as _wait_for

from gateway.j1939.address_claim import CLAIMED
from gateway.j1939.config import NodeSpec
from gateway.j1939.dm import Dtc, decode_dm, encode_dm
from gateway.j1939.name import Name
from gateway.j1939.pgn import PGN_DM1

pytestmark = pytest.mark.vcan

GATEWAY = Name(identity_number=2, manufacturer_code=2047, function=130, industry_group=3, arbitrary_address_capable=1)
ECM = Name(identity_number=3, manufacturer_code=2047, function=3, industry_group=3)
PROPRIETARY_A = 0xEF00          # PDU1, destination-specific: what the kernel sends us by TP.CMDT
PROPRIETARY_B = 0xFF42          # PDU2, broadcast: by TP.BAM


def Driver(channel, nodes) -> NodeDriver:
    """Our J1939 node on a SocketCAN raw socket of ``channel`` (tests/node_driver.py)."""
    bus = can.Bus(interface="socketcan", channel=channel)
    return NodeDriver(bus, nodes, recv_timeout_s=0.005, send_timeout_s=1.0, join_timeout_s=10.0)


def wait_for(cond, timeout_s=120.0):
    return _wait_for(cond, timeout_s, 0.05)


def _j1939_socket(channel, addr, *, broadcast=False, promisc=False):
    if not hasattr(socket, "CAN_J1939"):
        pytest.fail("this Python has no socket.CAN_J1939", pytrace=False)
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_J1939)
    except OSError as exc:
        pytest.fail(f"no kernel J1939 socket ({exc}): is the can_j1939 module loaded?", pytrace=False)
    if broadcast:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    if promisc:
        # SOL_CAN_J1939 = SOL_CAN_BASE (100) + CAN_J1939 (linux/can/j1939.h); Python names only the option
        s.setsockopt(getattr(socket, "SOL_CAN_J1939", 100 + socket.CAN_J1939),
                     getattr(socket, "SO_J1939_PROMISC", 2), 1)
    s.bind((channel, socket.J1939_NO_NAME, socket.J1939_NO_PGN, addr))
    return s


@pytest.fixture
def gateway_node(vcan_channel):
    d = Driver(vcan_channel, [NodeSpec("gateway", 0x80, GATEWAY), NodeSpec("transmission", 0x03, ECM)]).start()
    try:
        assert wait_for(lambda: all(c.state == CLAIMED for c in d.node.claimers)), "our claims did not settle"
        yield d
    finally:
        d.stop()


def test_j1939acd_claims_our_address_and_we_honour_it(gateway_node, vcan_channel, tmp_path, tools):
    if shutil.which("j1939acd") is None:
        pytest.fail("j1939acd (can-utils) is not on PATH", pytrace=False)
    theirs = 0x0000_0000_0042_0001                       # no arbitrary-address bit: beats ours
    procs = tools.Procs(tmp_path, vcan_channel)
    try:
        acd = procs.start("j1939acd", ["j1939acd", "-r", "128", "-c", str(tmp_path / "acd.cache"),
                                       f"{theirs:016x}", vcan_channel])
        d = gateway_node
        assert wait_for(lambda: d.node.address_of("gateway") not in (None, 0x80)), \
            f"loaderhil kept 0x80; j1939acd: {acd.stderr()[-800:]} counts {d.node.counts}"
        with d.lock:
            claim = d.node.claims.get(0x80)
            s = d.node.summary()
        assert claim is not None and claim[0] == theirs          # their claim, with the NAME decoded
        assert Name.unpack(claim[0]) == Name(identity_number=0x20001, manufacturer_code=2)
        assert s["counts"]["contention_moved"] == 1
        assert d.node.address_of("transmission") == 0x03
        tools.report("j1939acd", {"our_new_address": d.node.address_of("gateway"),
                                  "their_name": f"0x{theirs:016X}"})
    finally:
        procs.close()


#: our TP receiver's counts that say a session ended by a J1939-21 timer or an abort (tp_ prefixed in the
#: node's summary): on a starved guest the kernel's packets can come later than T1 (750 ms) allows
TIMER_ENDED = ("tp_cmdt_timeout", "tp_bam_timeout", "tp_abort_received", "tp_dt_without_session")


def _tp_counts(d) -> dict:
    with d.lock:
        return dict(d.node.summary()["counts"])


def _send_by_kernel_tp(d, s, channel, payload, pgn, da, attempts=3) -> int:
    """Send ``payload`` through the kernel's J1939 socket ``s`` and wait until our node reassembled it.  A
    session that a J1939-21 timer (or the peer's abort) ended, which our counts show, is correct protocol
    behaviour on a starved guest, not a defect: the transfer is sent again (at most ``attempts`` times).
    Anything else fails at once, with all the counts.  Returns the retries."""
    for retry in range(attempts):
        before = _tp_counts(d)
        s.sendto(payload, (channel, socket.J1939_NO_NAME, pgn, da))
        if wait_for(lambda: any(p == pgn for _, p, *_ in list(d.node.tp_messages)), timeout_s=30.0):
            return retry
        after = _tp_counts(d)
        ended = {k: after.get(k, 0) - before.get(k, 0) for k in TIMER_ENDED if after.get(k, 0) != before.get(k, 0)}
        assert ended, f"PGN 0x{pgn:04X} not reassembled, no timer or abort ended it: {after}"
    pytest.fail(f"PGN 0x{pgn:04X} not reassembled in {attempts} transfers, each ended by a timer or an abort: "
                f"{_tp_counts(d)}", pytrace=False)


def test_kernel_socket_cmdt_and_bam_reassembled_by_us(gateway_node, vcan_channel, tools):
    d = gateway_node
    payload = bytes((i * 7 + 3) & 0xFF for i in range(100))
    bam = payload[:50]
    s = _j1939_socket(vcan_channel, 0x20, broadcast=True)
    try:
        retries = [_send_by_kernel_tp(d, s, vcan_channel, payload, PROPRIETARY_A, 0x80),             # TP.CMDT to us
                   _send_by_kernel_tp(d, s, vcan_channel, bam, PROPRIETARY_B, socket.J1939_NO_ADDR)]  # TP.BAM
    finally:
        s.close()
    with d.lock:
        got = {(pgn, sa, da): data for _, pgn, sa, da, data in d.node.tp_messages}
        counts = dict(d.node.summary()["counts"])
    tools.report("j1939 kernel TP: transfers sent again after a timer or abort (CMDT, BAM); our TP counts",
                 [retries, {k: v for k, v in counts.items() if k.startswith("tp_")}])
    assert got[(PROPRIETARY_A, 0x20, 0x80)] == payload
    assert got[(PROPRIETARY_B, 0x20, 0xFF)] == bam
    assert counts["tp_cmdt_complete"] == 1 and counts["tp_bam_complete"] == 1


def test_our_bam_received_by_a_kernel_socket(gateway_node, vcan_channel):
    d = gateway_node
    s = _j1939_socket(vcan_channel, 0x30, broadcast=True, promisc=True)
    s.settimeout(5.0)
    dtcs = [Dtc(191, 2, 1), Dtc(161, 2, 1), Dtc(190, 9, 4), Dtc(0x7FFFE, 31, 126)]
    payload = encode_dm(dtcs, lamps={"amber_warning": 1})
    try:
        with d.lock:
            assert d.node.broadcast(PGN_DM1, 0x03, payload, time.monotonic_ns())
        end = time.monotonic() + 120
        got = None
        while time.monotonic() < end and got is None:
            try:
                data, addr = s.recvfrom(2048)
            except TimeoutError:
                continue
            if addr[2] == PGN_DM1 and addr[3] == 0x03:
                got = data
    finally:
        s.close()
    assert got == payload
    m, _ = decode_dm(got)
    assert m is not None and m.dtcs == tuple(dtcs)


CAMPAIGN = """
[campaign]
name = "j1939_realtime"
rate_hz = 100

[[case]]
name = "frozen output speed: the ECM's multi-packet DM1"
requested_gear = { time_s = [0.5, 1.5, 3.5], gear = ["1F", "2F", "3F"] }
[case.scenario]
duration_s = 7.0
accel_pedal_pct = { time_s = [0.0, 0.6, 0.9], value = [0.0, 0.0, 100.0] }
operator = { time_s = [0.0, 0.0], event = ["mode_manual", "lever_N"] }
[[case.fault]]
target = "ETC1.TransOutputShaftSpeed"
kind = "freeze"
start_s = 2.5
duration_s = 4.0
[[case.expect.dtc]]
spn = 191
fmi = 2
sa = 3
after = "fault:ETC1.TransOutputShaftSpeed:freeze"
within_ms = 3000
"""


def _wait_for_ecm(channel: str, timeout_s: float = 180.0) -> None:
    bus = can.Bus(interface="socketcan", channel=channel)
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = bus.recv(timeout=1.0)
            if m is not None and m.arbitration_id == 0x0CFF1003:
                return
        pytest.fail(f"the emulator sent no TRANS_SOLENOID_STATE on {channel} within {timeout_s:.0f} s", pytrace=False)
    finally:
        bus.shutdown()


def test_three_nodes_and_the_ecm_dm1_with_a_separate_emulator(tmp_path, vcan_channel, tools):
    camp = tmp_path / "j1939.toml"
    camp.write_text(CAMPAIGN)
    procs = tools.Procs(tmp_path, vcan_channel)
    try:
        emu = procs.emulator("--duration", "900")
        _wait_for_ecm(vcan_channel)
        emu.renice(-10)            # the 1-vCPU guest: a starved emulator goes silent (conftest.Proc.renice)
        junit = tmp_path / "junit.xml"
        r = subprocess.run([*tools.loaderhil_cmd(), "test", str(camp), "--interface", "socketcan", "--channel",
                            vcan_channel, "--rate-hz", "100", "--junitxml", str(junit), "--out", str(tmp_path / "rec"),
                            "-p", "no:cacheprovider"], capture_output=True, text=True, timeout=900, cwd=tmp_path)
        emu.stop()
    finally:
        procs.close()
    ecm = emu.json()
    assert r.returncode == 0, (r.stdout[-3000:] + r.stderr[-2000:] + f"\nemulator: {ecm.get('diagnostics')} "
                               f"{ecm.get('j1939')} {ecm.get('selected_gears', [])[-6:]}")
    case = next(ET.parse(junit).getroot().iter("testcase"))
    props = {p.get("name"): p.get("value") for p in case.iter("property")}
    from gateway.recording import open_recording  # noqa: PLC0415

    rec = open_recording(props["recording"])
    claims = {(f.direction, f.arbitration_id) for f in rec.frames() if (f.arbitration_id >> 8) & 0xFFFF == 0xEEFF}
    assert {("tx", 0x18EEFF00), ("tx", 0x18EEFF80), ("rx", 0x18EEFF03)} <= claims
    events = [v for _, _, v in rec.decoded(["/events"])]
    ecm_claims = [e for e in events if e["kind"] == "j1939_address_claim" and e["detail"]["sa"] == 3]
    assert ecm_claims and ecm_claims[0]["detail"]["name"]["function"] == 3
    dm1 = [v for _, _, v in rec.decoded(["/j1939/dm1"])]
    multi = [m for m in dm1 if m["multi_packet"] and m["sa"] == 3]
    assert multi, dm1[-3:]
    spn_fmi = {(d["spn"], d["fmi"]) for m in multi for d in m["dtcs"]}
    assert (191, 2) in spn_fmi
    tools.report("j1939 realtime", {"dm1_messages": len(dm1), "multi_packet": len(multi),
                                    "dtcs": sorted(spn_fmi)})
