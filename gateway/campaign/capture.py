"""What a campaign case keeps of its run: a record sink that tees to the MCAP recorder.

:class:`CaptureSink` is a :class:`gateway.interfaces.RecordSink`.  The loop hands it every frame,
decoded signal set, model state, statistics record and event; it keeps, in memory, what the
expectations and the report need (every frame with its time, direction and bytes; every event; the
model state on a ``trace_rate_hz`` grid) and forwards everything to an inner sink (the case's
:class:`gateway.recording.Recorder`, or a :class:`~gateway.interfaces.NullRecorder`), the state on
the recording's own ``state_rate_hz`` grid (the recorder itself is opened to keep every state call
it gets).  The simulated-time engine also hands it whole blocks of model states computed in C
(:meth:`CaptureSink.state_block`): the same rows the per-step calls would have given.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import can
import numpy as np

from gateway.interfaces import NullRecorder, RecordSink
from powertrain.signals import OUTPUTS

_FAR_PAST = -(1 << 62)


class _Grid:
    """``decimated_state``'s fixed grid (gateway.recording.backend), as a reusable decision."""

    __slots__ = ("period_ns", "next_ns")

    def __init__(self, period_ns: int):
        self.period_ns = period_ns
        self.next_ns = _FAR_PAST

    def keep(self, t: int) -> bool:
        if t < self.next_ns:
            return False
        p = self.period_ns
        if p:
            nxt = self.next_ns + p
            self.next_ns = nxt if nxt > t else t + p
        return True

    def kept_in(self, t_first: int, step_ns: int, n: int) -> list[int]:
        """Indices ``j`` of ``t_first + j * step_ns`` (j < n) the grid keeps, advancing it."""
        out = []
        j = 0
        while j < n:
            t = t_first + j * step_ns
            if t >= self.next_ns:
                self.keep(t)
                out.append(j)
                j += 1
                if not self.period_ns:
                    continue
            else:
                j = max(j + 1, -(-(self.next_ns - t_first) // step_ns))
        return out


class CaptureSink:
    """See the module docstring.  ``frames``: ``(t_ns, direction, arbitration_id, data)``;
    ``events``: ``(t_ns, kind, detail)``; :meth:`trace` the kept states."""

    @property
    def failed(self) -> bool:
        return self.inner.failed

    def __init__(self, inner: RecordSink | None = None, *, trace_rate_hz: float | None = 1000.0,
                 record_rate_hz: float | None = 100.0, capacity: int = 1 << 16, now_ns: Any = None):
        self.inner: RecordSink = inner if inner is not None else NullRecorder()
        self.shares_gil = self.inner.shares_gil
        self._now = now_ns
        self._frames: list[tuple[int | None, float, str, int, Any]] = []
        self.events: list[tuple[int, str, dict]] = []
        self._trace_grid = _Grid(int(round(1e9 / trace_rate_hz)) if trace_rate_hz else 0)
        self._rec_grid = _Grid(int(round(1e9 / record_rate_hz)) if record_rate_hz else 0)
        self._rows = np.empty((capacity, len(OUTPUTS)), dtype=np.float64)
        self._t = np.empty(capacity, dtype=np.int64)
        self._n = 0
        # forwarded per frame and per signal set: nothing to forward to a NullRecorder (a case run
        # without a recording), bound here once
        null = type(self.inner) is NullRecorder     # exactly: a subclass may record
        self._inner_frame = None if null else self.inner.frame
        self._inner_signals = None if null else self.inner.signals
        self._inner_state = self.inner.state
        #: the earliest log time at which :meth:`state` keeps anything (the engine skips calls before it)
        self.next_state_ns = _FAR_PAST

    # ------------------------------------------------------------------ RecordSink
    def now_ns(self) -> int:
        return self._now() if self._now is not None else self.inner.now_ns()

    def frame(self, msg: can.Message, direction: str = "rx", bus: str = "can0",
              log_time_ns: int | None = None) -> bool:
        # the message's own fields, not a copy of its data (its senders build a new message per frame
        # and never touch it again): the tuples of :attr:`frames` are made when they are read.  Not the
        # message itself: a tuple of plain values is untracked by the cyclic collector, a kept
        # can.Message is traversed by every full collection for the rest of the session
        self._frames.append((log_time_ns, msg.timestamp, direction, msg.arbitration_id, msg.data))
        f = self._inner_frame
        return f(msg, direction=direction, bus=bus, log_time_ns=log_time_ns) if f is not None else True

    @property
    def frames(self) -> list[tuple[int, str, int, bytes]]:
        """Every frame so far: ``(log time ns, direction, arbitration_id, data)``."""
        return [(t if t is not None else int(round(ts * 1e9)), d, fid, bytes(data))
                for t, ts, d, fid, data in self._frames]

    def frames_since(self, t0_ns: int, frame_id: int | None = None) -> list[tuple[float, str, int, bytes]]:
        """:attr:`frames` with the time in s from ``t0_ns`` (only those of ``frame_id``, if given)."""
        fr = self._frames if frame_id is None else [f for f in self._frames if f[3] == frame_id]
        return [(((t if t is not None else int(round(ts * 1e9))) - t0_ns) / 1e9, d, fid, bytes(data))
                for t, ts, d, fid, data in fr]

    def signals(self, message_name: str, log_time_ns: int, values: Sequence[float]) -> bool:
        f = self._inner_signals
        return f(message_name, log_time_ns, values) if f is not None else True

    def state(self, log_time_ns: int, outputs: Sequence[float]) -> bool:
        if log_time_ns < self.next_state_ns:          # the common case: neither grid keeps this step
            return False
        if self._trace_grid.keep(log_time_ns):
            self._append(log_time_ns, outputs)
        kept = self._rec_grid.keep(log_time_ns) and self._inner_state(log_time_ns, outputs)
        self._next_state()
        return kept

    def _next_state(self) -> None:
        a, b = self._trace_grid, self._rec_grid
        # a grid of period 0 keeps everything: no skipping
        self.next_state_ns = _FAR_PAST if not (a.period_ns and b.period_ns) else min(a.next_ns, b.next_ns)

    def stats(self, log_time_ns: int, values: Mapping[str, Any]) -> bool:
        return self.inner.stats(log_time_ns, values)

    def event(self, log_time_ns: int, kind: str, detail: Mapping[str, Any] | None = None) -> bool:
        self.events.append((log_time_ns, kind, dict(detail or {})))
        return self.inner.event(log_time_ns, kind, detail)

    # ------------------------------------------------------------------ blocks and read-back
    def state_block(self, t_first_ns: int, step_ns: int, rows: np.ndarray) -> None:
        """States of ``len(rows)`` consecutive steps from ``t_first_ns`` (the simulated-time engine)."""
        n = len(rows)
        g = self._trace_grid
        if g.period_ns <= step_ns and t_first_ns >= g.next_ns:      # every row: one copy
            k = self._n
            while k + n > len(self._t):
                self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
                self._t = np.concatenate([self._t, np.empty_like(self._t)])
            self._rows[k:k + n] = rows
            self._t[k:k + n] = t_first_ns + np.arange(n, dtype=np.int64) * step_ns
            self._n = k + n
            last = t_first_ns + (n - 1) * step_ns
            g.next_ns = last + g.period_ns if g.period_ns else last
        else:
            for j in g.kept_in(t_first_ns, step_ns, n):
                self._append(t_first_ns + j * step_ns, rows[j])
        for j in self._rec_grid.kept_in(t_first_ns, step_ns, n):
            self._inner_state(t_first_ns + j * step_ns, rows[j])
        self._next_state()

    def _append(self, t: int, row: Any) -> None:
        n = self._n
        if n == len(self._t):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
            self._t = np.concatenate([self._t, np.empty_like(self._t)])
        self._rows[n] = row
        self._t[n] = t
        self._n = n + 1

    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        """(log times ns, rows) of the kept model states."""
        return self._t[: self._n].copy(), self._rows[: self._n].copy()
