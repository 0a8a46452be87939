"""The two per-message memos of the frame path give what the uncached path gives, and stay bounded.

* the gateway's receiver keeps the frame checks' verdict per (identifier, payload)
  (``RxState.verdicts``, :data:`gateway.rx.VERDICT_MEMO` entries at most);
* the ECM emulator keeps the sealed payload per tuple of values for frames sent without a fault
  (``_EcmMsg.payloads``, :data:`gateway.ecm.emulator.PAYLOAD_MEMO` entries at most).

The campaign tests (``tests/test_campaign_simtime.py``: KPIs bit for bit against the shipped baseline)
would see a wrong entry too; these check every entry against its oracle directly, with the bounds
made small so that the memos fill past them and are cleared many times."""
from __future__ import annotations

import random

import can
import numpy as np
from fake_time import FakeTime

import gateway.ecm.emulator as emulator_mod
import gateway.rx as rx_mod
from gateway.ecm.emulator import EcmEmulator, _payload
from gateway.interfaces import NullRecorder, OperatorState
from gateway.mapping import load_mapping
from gateway.rx import Receiver, validate_ecm_frame
from gateway.telemetry import Telemetry
from gateway.watchdog import EcmWatchdog
from powertrain.signals import IN, INPUTS

MS = 1_000_000


def test_the_receivers_verdicts_equal_the_frame_checks_and_stay_bounded(monkeypatch):
    bound = 16
    monkeypatch.setattr(rx_mod, "VERDICT_MEMO", bound)
    mapping = load_mapping()
    wd = EcmWatchdog(50e6, 250e6, 3)
    tel = Telemetry(NullRecorder())
    r = Receiver(mapping, watchdog=wd, telemetry=tel, op=OperatorState(), cab_mode=False,
                 solenoid_inputs={i for n, i in IN.items() if n.startswith("solenoid_")},
                 channel_name="memo", max_events_per_reason=5, clock=lambda: 0)
    r.start(0, np.zeros(len(INPUTS)), NullRecorder(), 0)
    rng = random.Random(7)
    ids = list(mapping.rx)
    for i in range(3000):
        fid = ids[i % len(ids)]
        st = r.states[fid]
        n = st.spec.mc.length if rng.random() < 0.9 else rng.randrange(0, 9)
        data = bytes(rng.randrange(256) for _ in range(n)) if rng.random() < 0.7 else bytes(n)
        r.on_frame(can.Message(arbitration_id=fid, is_extended_id=True, data=data, timestamp=0.0), i * MS, i)
        got = st.verdicts.get((fid, data))
        assert got == validate_ecm_frame(st.spec, fid, data), (fid, data.hex())
        assert len(st.verdicts) <= bound


def test_the_emulators_payloads_equal_the_encoder_and_stay_bounded(monkeypatch):
    bound = 5                  # fewer than the 16 counter values: cleared again and again
    monkeypatch.setattr(emulator_mod, "PAYLOAD_MEMO", bound)
    mapping = load_mapping()
    ft = FakeTime(0)
    bus = can.Bus(interface="virtual", channel="memo-emu")
    try:
        emu = EcmEmulator(bus, mapping, clock=ft.clock)
        emu.start(0)
        msgs = [m for m in emu.msgs if m.payloads is not None]
        assert msgs, "no message uses the payload memo"
        for k in range(1, 2000):
            ft.t = k * MS
            emu.poll(ft.t)
            for m in msgs:
                assert len(m.payloads) <= bound
                for key, data in m.payloads.items():
                    vals = list(key)
                    counter = vals[m.spec.counter_idx] if m.spec.counter_idx >= 0 else 0
                    assert _payload(m, vals, counter) == data, (m.name, key)
        assert all(m.sent >= 1_900 * MS // m.period_ns for m in msgs)      # every frame went through it
    finally:
        bus.shutdown()
