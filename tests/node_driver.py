"""Our J1939 node (:class:`gateway.j1939.node.J1939Node`) on a python-can bus, driven by a thread: receive ->
``on_frame``, then ``poll``.  Shared by the can-j1939 oracle tests (python-can ``virtual`` bus,
tests/test_j1939_oracle.py) and the kernel J1939 stack tests (SocketCAN vcan, tests/vcan/test_j1939.py).

The driver takes the bus, it never opens one (the caller's interface and channel); ``lock`` guards the node
between the thread and the test; conditions are polled with :func:`wait_for`, no duration is asserted."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from gateway.j1939.node import J1939Node


class NodeDriver:
    """``nodes`` (``gateway.j1939.config.NodeSpec``) as one J1939Node on ``bus``; ``events``: its (kind, detail)."""

    def __init__(self, bus: can.BusABC, nodes, *, recv_timeout_s: float, send_timeout_s: float | None = None,
                 join_timeout_s: float = 5.0):
        self.bus = bus
        self.recv_timeout_s = recv_timeout_s
        self.send_timeout_s = send_timeout_s
        self.join_timeout_s = join_timeout_s
        self.events: list[tuple[str, dict]] = []
        self.node = J1939Node(nodes, self._send, on_event=lambda t, k, d: self.events.append((k, d)))
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _send(self, can_id: int, data: bytes) -> bool:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True),
                          timeout=self.send_timeout_s)
        except can.CanError:
            return False
        return True

    def start(self) -> NodeDriver:
        with self.lock:
            self.node.start(time.monotonic_ns())
        self.thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.bus.recv(timeout=self.recv_timeout_s)
            with self.lock:
                now = time.monotonic_ns()
                if m is not None:
                    self.node.on_frame(m, now)
                self.node.poll(now)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(self.join_timeout_s)
        self.bus.shutdown()


def wait_for(cond: Callable[[], bool], timeout_s: float, step_s: float) -> bool:
    """Poll ``cond`` every ``step_s`` until it holds or ``timeout_s`` has passed (a wait, never an assertion
    on a duration); -> its last value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return cond()
