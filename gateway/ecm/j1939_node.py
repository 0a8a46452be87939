"""The ECM emulator as a J1939 node (issue 12 item 6): it claims its address, answers requests and
reports its diagnosis as DM1.

:class:`EcmJ1939` wraps a :class:`~gateway.j1939.node.J1939Node` for the transmission (address and
NAME from ``gateway/data/j1939.toml``, ``[ecm]``):

* :meth:`start` claims 0x03 (Address Claimed, J1939-81); the emulator's own frames start at its t0:
  ``loaderhil emulate-ecm`` (its own process) starts 250 ms after the claim, an in-process emulator
  starts on the host's timeline;
* Requests: for a message it sends -> that message now; DM1 -> the active DTCs, DM2 -> the
  previously active ones; DM11 -> the active DTCs are cleared (occurrence counts reset; a fault
  still present is raised again at the next diagnosis tick) and a positive Acknowledgment; anything
  else to 0x03 -> NACK (J1939-21 5.4.2, by the node);
* DM1 every second and at once on a change of the active DTCs or lamps (J1939-73 5.7.1): one frame
  for up to one DTC, TP.BAM for more (packets 50 ms apart);
* Cannot Claim (a higher-priority NAME took 0x03): the emulator stops sending.

The DTCs come from the fault reactions of :mod:`gateway.ecm.diagnostics` (:data:`DTC_TABLE`,
documented in docs/gateway.md "J1939"): output speed lost -> SPN 191 FMI 9, output speed
implausible (frozen, offset, ...) -> SPN 191 FMI 2, engine speed lost -> SPN 190 FMI 9, input
(turbine) speed lost / implausible -> SPN 161 FMI 9 / FMI 2.  Lamps: amber warning with any active
DTC, red stop while the reaction is "neutral".
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import can

from gateway.bus import data_frame
from gateway.j1939.address_claim import CANNOT_CLAIM
from gateway.j1939.config import J1939Config, NodeSpec, load_config
from gateway.j1939.dm import Dtc, encode_dm
from gateway.j1939.node import J1939Node
from gateway.j1939.pgn import PGN_DM1, PGN_DM2, PGN_DM11, pgn_of
from gateway.j1939.request import ACK

#: (signal, diagnosis) -> (SPN, FMI): SPN 191 transmission output shaft speed, 190 engine speed,
#: 161 transmission input shaft speed (J1939-71); FMI 9 abnormal update rate, 2 data erratic,
#: intermittent or incorrect (J1939-73 table A1)
DTC_TABLE: dict[tuple[str, str], tuple[int, int]] = {
    ("output", "lost"): (191, 9),
    ("output", "implausible"): (191, 2),
    ("engine", "lost"): (190, 9),
    ("input", "lost"): (161, 9),
    ("input", "implausible"): (161, 2),
}
DM1_PERIOD_NS = 1_000_000_000
_NO_DTCS: frozenset[tuple[int, int]] = frozenset()
_NEVER = 1 << 62


class EcmJ1939:
    """See the module docstring."""

    def __init__(self, send: Callable[[can.Message], bool], msgs: Iterable[Any], *, config: J1939Config | None = None,
                 wall_offset_ns: int = 0):
        self.config = cfg = config if config is not None else load_config()
        self.address = cfg.ecm_address
        self._send_msg = send
        self.msgs = list(msgs)
        self.wall_offset_ns = wall_offset_ns
        self.node = J1939Node([NodeSpec(cfg.ecm_label, cfg.ecm_address, cfg.ecm_name)], self._send,
                              ecm_function=cfg.ecm_function, ecm_address=cfg.ecm_address)
        self._now = 0
        #: (spn, fmi) -> occurrence count
        self.active: dict[tuple[int, int], int] = {}
        self.previous: dict[tuple[int, int], int] = {}
        self.lamps = {"mil": 0, "red_stop": 0, "amber_warning": 0, "protect": 0}
        self._last_sent: tuple | None = None
        #: the DM1 state (active DTCs, lamps) as last computed by tick(); None: to be computed again
        self._state: tuple | None = None
        self._next_dm1 = 0
        self.dm1_sent = 0
        self.cleared = 0
        self.silenced = False
        addr = cfg.ecm_address
        for m in self.msgs:
            self.node.provide(addr, pgn_of(m.mc.frame_id), self._due_now(m))
        self.node.provide(addr, PGN_DM1, lambda now, req: self.dm1_payload())
        self.node.provide(addr, PGN_DM2, lambda now, req: encode_dm(self._dtcs(self.previous)))
        self.node.provide(addr, PGN_DM11, lambda now, req: self.clear())

    # ---------------------------------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes) -> bool:
        return self._send_msg(data_frame((self._now + self.wall_offset_ns) / 1e9, can_id, True, data))

    @staticmethod
    def _due_now(m: Any) -> Callable[[int, int], None]:
        def answer(now: int, requester: int) -> None:
            if now < m.next_due < _NEVER:
                m.next_due = now
        return answer

    @staticmethod
    def _dtcs(table: dict[tuple[int, int], int]) -> list[Dtc]:
        return [Dtc(spn, fmi, min(oc, 126)) for (spn, fmi), oc in sorted(table.items())]

    def dm1_payload(self) -> bytes:
        return encode_dm(self._dtcs(self.active), lamps=self.lamps)

    def clear(self) -> int:
        """DM11: clear the active DTCs (a fault still present comes back at the next tick)."""
        self.previous.update(self.active)
        self.active.clear()
        self._state = None
        self.cleared += 1
        self._next_dm1 = 0
        return ACK

    # ---------------------------------------------------------------------------------------------
    def start(self, now: int, t0: int) -> None:
        """Claim at ``now``; the emulator's own frames start at ``t0`` (claim settled by then)."""
        self._now = now
        self.active.clear()
        self.previous.clear()
        self._last_sent = None
        self._state = None
        self._next_dm1 = t0
        self.silenced = False
        self.node.start(now)
        for c in self.node.claimers:
            c.ready_at_ns = min(c.ready_at_ns, t0)

    def on_frame(self, msg: can.Message, now: int) -> bool:
        self._now = now
        return self.node.on_frame(msg, now)

    def tick(self, now: int, faulty: dict[str, str | None], reaction: str | None) -> None:
        """After each diagnosis tick (10 ms): DTCs from the diagnosis, DM1 when due, timers, BAM packets."""
        self._now = now
        node = self.node
        node.poll(now)
        if self.silenced:
            return
        if node.claimers[0].state == CANNOT_CLAIM:
            self.silenced = True
            for m in self.msgs:
                m.next_due = _NEVER
            return
        active = self.active
        # only a diagnosis (a non-empty name) is in the table: with none, nothing to look up
        want = {DTC_TABLE[sf] for sf in faulty.items() if sf in DTC_TABLE} if any(faulty.values()) else _NO_DTCS
        changed = False
        if want or active:                  # else nothing to raise or to clear (the common tick)
            for key in want:
                if key not in active:
                    active[key] = self.previous.pop(key, 0) + 1
                    changed = True
            for key in [k for k in active if k not in want]:
                self.previous[key] = active.pop(key)
                changed = True
        lamps = self.lamps
        amber = 1 if active else 0
        red = 1 if reaction == "neutral" else 0
        state = self._state
        # the sorted tuples only when the DTCs or the lamps changed (they are compared every 10 ms)
        if changed or state is None or lamps["amber_warning"] != amber or lamps["red_stop"] != red:
            lamps["amber_warning"] = amber
            lamps["red_stop"] = red
            state = self._state = (tuple(sorted(active)), tuple(sorted(lamps.items())))
        if state != self._last_sent or now >= self._next_dm1:
            if not node.claimers[0].may_send(now):
                return
            if node.broadcast(PGN_DM1, self.address, self.dm1_payload(), now):
                self.dm1_sent += 1
                self._last_sent = state
                self._next_dm1 = now + DM1_PERIOD_NS
            # else: a BAM still in progress; the change goes out at the next poll

    def summary(self) -> dict:
        return {"address": self.node.claimers[0].address, "state": self.node.claimers[0].state,
                "dm1_sent": self.dm1_sent, "dm11_cleared": self.cleared,
                "active_dtcs": [{"spn": s, "fmi": f, "oc": oc} for (s, f), oc in sorted(self.active.items())],
                "counts": dict(self.node.counts)}


__all__ = ["DM1_PERIOD_NS", "DTC_TABLE", "EcmJ1939"]
