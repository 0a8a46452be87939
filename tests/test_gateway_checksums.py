"""gateway.checksums: the algorithm registry, bound when the mapping loads; adding an algorithm."""
from __future__ import annotations

from pathlib import Path

import can
import pytest
from fake_time import FakeTime
from hypothesis import given, settings
from hypothesis import strategies as st

import powertrain
from gateway import checksums
from gateway.checksums import (
    ALGORITHMS,
    Bound,
    Field,
    FrameLayout,
    bind_j1939_tsc1,
    j1939_tsc1_checksum,
    seal_j1939_tsc1,
)
from gateway.ecm import EcmEmulator, FaultPlan
from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import DEFAULT_MAPPING, MappingError, load_mapping
from gateway.rx import BAD_CHECKSUM, OK, validate_ecm_frame

DBC = Path(__file__).resolve().parent.parent / "dbc" / "loaderhil.dbc"
TEXT = DEFAULT_MAPPING.read_text()
STATE_ID = 0x0CFF1003
TSC1_LAYOUT = FrameLayout("M", 8, Field("AliveCounter", 7, 56, 4), Field("Checksum", 8, 60, 4))


def write(tmp_path, text):
    p = tmp_path / "mapping.toml"
    p.write_text(text.replace('dbc = "../../dbc/loaderhil.dbc"', f'dbc = "{DBC}"'))
    return p


def problems(tmp_path, text):
    with pytest.raises(MappingError) as ei:
        load_mapping(write(tmp_path, text))
    return ei.value.problems


def test_registry_holds_the_mapping_names_in_order():
    assert list(ALGORITHMS)[:2] == ["j1939_tsc1", "none"]


def test_the_mapping_binds_the_algorithm_per_message():
    m = load_mapping()
    by_name = {s.mc.name: s for s in m.rx.values()}
    for name in ("TRANS_SOLENOID_STATE", "TRANS_SOLENOID_CURRENT"):
        assert by_name[name].checksum == "j1939_tsc1"
        assert callable(by_name[name].check) and by_name[name].seal is seal_j1939_tsc1
    etc2 = by_name["ETC2"]
    assert etc2.checksum == "none" and etc2.check is None and etc2.seal is None


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=7, max_size=7), counter=st.integers(0, 15),
       frame_id=st.integers(0, (1 << 29) - 1), wrong=st.integers(1, 15))
def test_bound_tsc1_check_is_the_tsc1_checksum(payload, counter, frame_id, wrong):
    """The bound check (inlined for speed) agrees with j1939_tsc1_checksum on every frame."""
    check = bind_j1939_tsc1(TSC1_LAYOUT, []).check
    assert check is not None
    data = seal_j1939_tsc1(frame_id, payload + b"\0", counter)
    values = [0] * 9
    values[7], values[8] = data[7] & 0x0F, data[7] >> 4
    assert check(frame_id, data, values)
    values[8] = (values[8] + wrong) & 0x0F
    assert not check(frame_id, data, values)


@pytest.mark.parametrize("layout,expected", [
    (FrameLayout("M", 8, Field("C", 0, 0, 4), Field("S", 1, 60, 4)),
     ["counter C must be the 4-bit field at bit 56 (TSC1 layout, byte 8 bits 1-4)"]),
    (FrameLayout("M", 8, Field("C", 0, 56, 4), Field("S", 1, 60, 3)),
     ["checksum S must be the 4-bit field at bit 60 (TSC1 layout, byte 8 bits 5-8)"]),
    (FrameLayout("M", 8, Field("C", 0, 56, 4), None),
     ["checksum_algorithm j1939_tsc1 needs both `counter` and `checksum`"]),
    (FrameLayout("M", 6, Field("C", 0, 56, 4), Field("S", 1, 60, 4)),
     ["j1939_tsc1 needs an 8-byte message (M has 6)"]),
])
def test_tsc1_knows_its_own_layout(layout, expected):
    found: list[str] = []
    bind_j1939_tsc1(layout, found)
    assert found == expected


def test_layout_problems_keep_their_text_in_the_mapping_error(tmp_path):
    text = TEXT.replace('message = "TRANS_SOLENOID_CURRENT"\ncounter = "AliveCounter"',
                        'message = "TRANS_SOLENOID_CURRENT"\ncounter = "Solenoid1Current"')
    assert problems(tmp_path, text) == [
        "[[ecm_messages]] TRANS_SOLENOID_CURRENT: counter Solenoid1Current must be the 4-bit field at bit 56 "
        "(TSC1 layout, byte 8 bits 1-4)"]


def test_unknown_algorithm_lists_the_registry(tmp_path):
    text = TEXT.replace('checksum_algorithm = "j1939_tsc1"   #', 'checksum_algorithm = "crc8"   #')
    assert problems(tmp_path, text) == [
        "[[ecm_messages]] TRANS_SOLENOID_STATE: unknown checksum_algorithm 'crc8' (known: j1939_tsc1, none)"]


def test_none_needs_only_a_4_bit_counter(tmp_path):
    text = TEXT.replace('message = "ETC2"\nwatchdog = false', 'message = "ETC2"\ncounter = "TransCurrentGear"')
    (p,) = problems(tmp_path, text)
    assert p == ("[[ecm_messages]] ETC2: counter TransCurrentGear must be a 4-bit field "
                 "(the alive counter counts +1 mod 16)")


def test_register_refuses_a_name_twice():
    with pytest.raises(ValueError, match="already registered"):
        checksums.register("none", checksums.bind_none)


# ------------------------------------------------------------------------------------------------
# adding an algorithm: one function, one registry entry

def bind_toy_xor(layout: FrameLayout, problems: list[str]) -> Bound:
    """A toy: the 4-bit XOR of all nibbles of bytes 1-7 and the counter, in the checksum field.
    It takes its bit positions from the mapping's signals (any nibble-aligned byte-8 layout)."""
    ctr, cs = layout.counter, layout.checksum
    if ctr is None or cs is None or cs.length != 4 or cs.start % 4:
        problems.append("toy_xor needs a counter and a nibble-aligned 4-bit checksum")
        return Bound(None, None)
    byte, shift, ci, si = cs.start // 8, cs.start % 8, ctr.index, cs.index

    def xor(data, counter):
        x = counter & 0x0F
        for i, b in enumerate(data):
            if i != byte:
                x ^= (b & 0x0F) ^ (b >> 4)
        return x

    def check(frame_id, data, values):
        return xor(data, values[ci]) == values[si]

    def seal(frame_id, data, counter):
        b = bytearray(data)
        b[byte] = (b[byte] & ~(0x0F << shift) & 0xFF) | (xor(b, counter) << shift)
        return bytes(b)

    return Bound(check, seal)


@pytest.fixture
def toy_mapping(tmp_path):
    checksums.register("toy_xor", bind_toy_xor)
    try:
        yield load_mapping(write(tmp_path, TEXT.replace('checksum_algorithm = "j1939_tsc1"',
                                                        'checksum_algorithm = "toy_xor"')))
    finally:
        checksums.unregister("toy_xor")
    assert "toy_xor" not in ALGORITHMS


def test_a_registered_algorithm_seals_and_checks(toy_mapping):
    spec = toy_mapping.rx[STATE_ID]
    assert spec.checksum == "toy_xor"
    bus = can.Bus(interface="virtual", channel="toy-seal")
    rx = can.Bus(interface="virtual", channel="toy-seal")
    t = [0]
    emu = EcmEmulator(bus, toy_mapping, clock=lambda: t[0])
    emu.start(0)
    frames = []
    for k in range(300):
        t[0] = k * 1_000_000
        emu.poll(t[0])
        frames += [m for m in iter(lambda: rx.recv(timeout=0), None) if m.arbitration_id == STATE_ID]
    bus.shutdown()
    rx.shutdown()
    assert len(frames) == 30
    prev = -1
    for m in frames:
        reason, _values, prev = validate_ecm_frame(spec, STATE_ID, m.data, prev)
        assert reason == OK
    # the frames were sealed by the toy, not by TSC1 (at least one of them tells the two apart)
    assert any(j1939_tsc1_checksum(STATE_ID, m.data, m.data[7] & 0x0F) != m.data[7] >> 4 for m in frames)


@pytest.mark.parametrize("faults,bad", [((), 0), (("bad_checksum:0.5:inf:5",), 1)])
def test_gateway_and_emulator_speak_a_registered_algorithm(toy_mapping, faults, bad):
    bus_gw = can.Bus(interface="virtual", channel="toy-b2b", preserve_timestamps=True)
    bus_emu = can.Bus(interface="virtual", channel="toy-b2b", preserve_timestamps=True)
    ft = FakeTime()
    emu = EcmEmulator(bus_emu, toy_mapping, faults=FaultPlan(faults), clock=ft.clock)
    gw = Gateway(bus_gw, powertrain.Model(powertrain.load_params(), dt_s=0.001), toy_mapping,
                 config=GatewayConfig(realtime=False), clock=ft.clock, peers=(emu,))
    s = gw.run(1.0, waiter=ft, install_signal_handlers=False)
    bus_gw.shutdown()
    bus_emu.shutdown()
    assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] >= 50 and s["watchdog"]["state"] == "running"
    rejected = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    if bad:
        # a corrupt frame costs only itself: the next one is judged against the last trusted counter
        # (a jump of 2, one lost frame), not rejected as a skip (issue 9)
        assert rejected[BAD_CHECKSUM] >= 8 and set(rejected) == {BAD_CHECKSUM}
    else:
        assert s["rx"]["rejected_total"] == 0
