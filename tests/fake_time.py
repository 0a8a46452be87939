"""A simulated clock and waiter for the gateway's loop in tests: ``clock()`` reads it, ``wait(deadline)`` jumps
it to the deadline, plus an injected lateness for chosen cycles (``late``: cycle index -> extra ns).  ``work``
(cycle index -> ns) is what a simulated peer's poll advances it by (tests/test_gateway_loop.py)."""
from __future__ import annotations


class FakeTime:
    def __init__(self, t0_ns: int = 1_000_000_000):
        self.t = t0_ns
        self.late: dict[int, int] = {}      # cycle index -> extra ns of lateness
        self.work: dict[int, int] = {}      # cycle index -> ns the cycle's work takes
        self.k = -1                         # the index of the last wait

    def clock(self) -> int:
        return self.t

    def wait(self, deadline: int) -> int:
        self.k += 1
        self.t = max(self.t, deadline) + self.late.get(self.k, 0)
        return 0
