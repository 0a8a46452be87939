"""can-j1939 (PyPI, the `test` extra) as the oracle of gateway.j1939 on the python-can virtual bus
(issue 12 item 7): its multi-packet DM1 decoded identically by us, ours by it; its address claim
against ours.  Real threads (can-j1939 runs its own): conditions are polled with generous deadlines,
no duration is asserted."""
from __future__ import annotations

import itertools
import time

import can
import pytest
from node_driver import NodeDriver
from node_driver import wait_for as _wait_for

from gateway.j1939.address_claim import CLAIMED
from gateway.j1939.config import NodeSpec
from gateway.j1939.dm import Dtc, encode_dm
from gateway.j1939.name import Name
from gateway.j1939.pgn import PGN_DM1

j1939 = pytest.importorskip("j1939", reason="can-j1939 (pip install -e '.[test]')")

_n = itertools.count()
OURS = Name(identity_number=2, manufacturer_code=2047, function=130, industry_group=3, arbitrary_address_capable=1)


def Driver(channel, nodes) -> NodeDriver:
    """Our node on a virtual bus of ``channel`` (tests/node_driver.py)."""
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    return NodeDriver(bus, nodes, recv_timeout_s=0.002, join_timeout_s=5.0)


def wait_for(cond, timeout_s=20.0):
    return _wait_for(cond, timeout_s, 0.01)


def _their_ecu(channel, name, address):
    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="virtual", channel=channel, receive_own_messages=False)
    ca = j1939.ControllerApplication(name, address)
    ecu.add_ca(controller_application=ca)
    ca.start()
    return ecu, ca


def _close(ecu, ca):
    ca.stop()
    ecu.disconnect()
    ecu.stop()


DTCS = [{"spn": 191, "fmi": 2, "oc": 3}, {"spn": 161, "fmi": 2, "oc": 1}, {"spn": 0x7FFFE, "fmi": 31, "oc": 126},
        {"spn": 190, "fmi": 9, "oc": 5}]


def test_their_multi_packet_dm1_is_decoded_by_us():
    ch = f"j1939-oracle-{next(_n)}"
    ours = Driver(ch, [NodeSpec("gateway", 0x80, OURS)]).start()
    name = j1939.Name(arbitrary_address_capable=0, industry_group=3, function=3, identity_number=3,
                      manufacturer_code=2047)
    ecu, ca = _their_ecu(ch, name, 0x03)
    try:
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        dm1 = j1939.Dm1(ca)
        lamps = {"mil": j1939.DtcLamp.OFF, "rsl": j1939.DtcLamp.ON, "awl": j1939.DtcLamp.ON, "pl": j1939.DtcLamp.OFF}
        dm1.start_send(callback=lambda: (dict(lamps), [dict(d) for d in DTCS]), cycletime=0.5)
        assert wait_for(lambda: any(k == "j1939_dm1" and d["multi_packet"] for k, d in ours.events))
        with ours.lock:
            got = next(d for k, d in ours.events if k == "j1939_dm1" and d["multi_packet"])
            claims = dict(ours.node.claims)
        assert got["sa"] == 3
        assert [(d["spn"], d["fmi"], d["oc"]) for d in got["dtcs"]] == [(d["spn"], d["fmi"], d["oc"]) for d in DTCS]
        assert got["lamps"] == {"mil": 0, "red_stop": 1, "amber_warning": 1, "protect": 0}
        assert Name.unpack(claims[3][0]).function == 3          # their claim, decoded by us
        dm1.stop_send(dm1._send)
    finally:
        _close(ecu, ca)
        ours.stop()


def test_our_multi_packet_dm1_is_decoded_by_them():
    ch = f"j1939-oracle-{next(_n)}"
    ecm = Name(identity_number=3, manufacturer_code=2047, function=3, industry_group=3)
    ours = Driver(ch, [NodeSpec("transmission", 0x03, ecm)]).start()
    name = j1939.Name(arbitrary_address_capable=0, industry_group=3, function=130, identity_number=9,
                      manufacturer_code=2047)
    ecu, ca = _their_ecu(ch, name, 0x27)
    got = []
    try:
        dm1 = j1939.Dm1(ca)
        dm1.subscribe(lambda sa, lamps, dtcs, ts: got.append((sa, dict(lamps), [dict(d) for d in dtcs])))
        assert wait_for(lambda: ca.state == j1939.ControllerApplication.State.NORMAL)
        assert wait_for(lambda: ours.node.claimers[0].state == CLAIMED)
        payload = encode_dm([Dtc(d["spn"], d["fmi"], d["oc"]) for d in DTCS], lamps={"amber_warning": 1, "mil": 1})
        with ours.lock:
            assert ours.node.broadcast(PGN_DM1, 0x03, payload, time.monotonic_ns())
        assert wait_for(lambda: bool(got))
        sa, lamps, dtcs = got[0]
        assert sa == 3
        assert [(d["spn"], d["fmi"], d["oc"]) for d in dtcs] == [(d["spn"], d["fmi"], d["oc"]) for d in DTCS]
        assert lamps["awl"] == j1939.DtcLamp.ON and lamps["mil"] == j1939.DtcLamp.ON
        assert lamps["rsl"] == j1939.DtcLamp.OFF
    finally:
        _close(ecu, ca)
        ours.stop()


def test_address_claim_contention_against_theirs():
    """Their CA with a higher-priority NAME claims our 0x80: ours (arbitrary-address capable) moves;
    their CA without that capability claims our engine's 0x00 with a lower-priority NAME: it gives up."""
    ch = f"j1939-oracle-{next(_n)}"
    engine = Name(identity_number=1, manufacturer_code=2047, function=0, industry_group=3)
    ours = Driver(ch, [NodeSpec("engine", 0x00, engine), NodeSpec("gateway", 0x80, OURS)]).start()
    assert wait_for(lambda: all(c.state == CLAIMED for c in ours.node.claimers))
    strong = j1939.Name(arbitrary_address_capable=0, industry_group=3, function=130, identity_number=1,
                        manufacturer_code=1)
    weak = j1939.Name(arbitrary_address_capable=0, industry_group=3, function=0, identity_number=77,
                      manufacturer_code=2047)
    e1, c1 = _their_ecu(ch, strong, 0x80)
    e2, c2 = _their_ecu(ch, weak, 0x00)
    try:
        assert wait_for(lambda: c1.state == j1939.ControllerApplication.State.NORMAL)
        assert wait_for(lambda: ours.node.address_of("gateway") not in (None, 0x80))
        assert wait_for(lambda: c2.state == j1939.ControllerApplication.State.CANNOT_CLAIM)
        with ours.lock:
            assert ours.node.address_of("engine") == 0x00
            s = ours.node.summary()
        assert s["cannot_claim"] == []
        assert any(c["name"]["identity_number"] == 77 for c in s["cannot_claim_seen"])
        assert s["counts"]["contention_moved"] == 1 and s["counts"]["contention_won"] >= 1
    finally:
        _close(e1, c1)
        _close(e2, c2)
        ours.stop()
