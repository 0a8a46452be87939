"""The recorder: :class:`Recorder` records a gateway run to MCAP off the real-time thread -- raw CAN
frames, decoded signals, model state, loop statistics and events.

Design (details and schemas in ``docs/recording.md``):

* The real-time side never blocks, never waits for the disk and never serialises.  A backend
  carries the records to a writer, chosen once from :data:`BACKENDS` (as python-can's ``BACKENDS``
  or mcap's ``make_reader``): ``"process"`` (default, :mod:`~gateway.recording.backend_process`)
  packs one fixed-layout binary record per call into a shared-memory ring that a writer *process*
  drains, so the serialisation, compression and file writes share no GIL with the loop;
  ``"thread"`` (:mod:`~gateway.recording.backend_thread`, also for a stream ``path``) appends a
  tuple to a deque that a writer thread drains.  The recorder's real-time calls *are* the
  backend's, bound once as attributes of the recorder: a call costs the backend's code, nothing
  more.  Either way the queue is bounded (``RecorderConfig.queue_size`` records): when it is full
  the record is dropped and counted (:attr:`Recorder.dropped`); events and loop statistics have a
  small reserve beyond the bound, so a fault is still recorded while frames overflow.
* The writer (:class:`~gateway.recording.core.WriterCore`, the same code in the thread and in the
  process) serialises to JSON and appends to an MCAP chunk.  A chunk is compressed (zstd by
  default), written and flushed to the OS when it reaches ``chunk_size`` bytes or
  ``flush_interval_s`` after the last flush, so a process killed with SIGKILL leaves a file that
  reads back up to its last complete chunk.  No fsync: SIGKILL does not lose what the OS has.  A
  writer process whose gateway dies drains the ring and finishes the file.
* Rotation by size (``rotate_bytes``) and/or time (``rotate_seconds``): segments are complete,
  independent MCAP files named ``<stem>-0001.mcap``, ``<stem>-0002.mcap``, ... next to ``path``
  (:mod:`~gateway.recording.rotation`).
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from gateway import rt

from .backend import BackendFactory, BackendUnavailable, RecorderBackend, decimated_state
from .backend_process import ProcessBackend
from .backend_thread import ThreadBackend
from .config import RecorderConfig

#: the recorder backends by ``RecorderConfig.writer`` (see :mod:`gateway.recording.backend`)
BACKENDS: dict[str, BackendFactory] = {"process": ProcessBackend, "thread": ThreadBackend}
#: the backend that runs anywhere: used when the configured one cannot run here (``writer_note``)
FALLBACK = "thread"


def _writer_stat(name: str) -> property:
    return property(lambda self: self._backend.writer_stat(name), doc=f"the writer's {name} so far")


class Recorder:
    """Records a gateway run to MCAP off the real-time thread.  See the module docstring.

    ``path`` is a file path, a binary stream (no rotation; always the thread backend), or None (no
    file: only the live Foxglove view, when configured).  ``metadata`` is written as the
    ``loaderhil`` metadata record at the start of every file (see
    :func:`~gateway.recording.metadata.collect_metadata`).  ``dbc_codec`` gives the signal names
    (and units) of each DBC message for the tuple fast path of :attr:`signals` (see
    :mod:`~gateway.recording.signaldefs` for what it may be).

    :attr:`writer` names the backend that runs ("process" or "thread"; :attr:`writer_note` says
    why, if not the configured one).  The file is the same either way.
    """

    # -- the real-time calls: the backend's, bound once in __init__.  Each is O(1), never blocks
    # and never raises for a full queue; it returns True if the record is queued, False if it is
    # dropped (and counted in ``dropped``).
    #: ``frame(msg, direction="rx", bus="can0", log_time_ns=None)``: a ``can.Message``
    #: ("rx" = received by the gateway, "tx" = sent); the log time is ``msg.timestamp`` (s) or, when
    #: that is 0, :meth:`now_ns`
    frame: Callable[..., bool]
    #: ``frame_raw(log_time_ns, arbitration_id, data, direction="rx", bus="can0", extended=True,
    #: remote=False, error=False, dlc=None, fd=False)``: a frame without a ``can.Message``
    #: (``data`` immutable bytes)
    frame_raw: Callable[..., bool]
    #: ``signals(message_name, log_time_ns, values)``: decoded signals of one DBC message, a tuple
    #: in the codec's signal order (fast path) or a mapping name -> physical value
    signals: Callable[[str, int, Any], bool]
    #: ``state(log_time_ns, outputs)``: the model outputs (``powertrain.signals.OUTPUTS`` order),
    #: kept at ``state_rate_hz`` on a fixed grid; the other calls return False at once
    state: Callable[[int, Any], bool]
    #: ``stats(log_time_ns, values)``: loop statistics (a flat mapping name -> number), ~1 Hz
    stats: Callable[[int, Mapping[str, Any]], bool]
    #: ``event(log_time_ns, kind, detail=None)``: ``kind`` e.g. "fault", "fault_cleared",
    #: "mode_change", "shift", "watchdog"; ``detail`` is free-form (optional keys "message" and
    #: "level" give the text and the foxglove.LogLevel of the ``/log`` copy)
    event: Callable[..., bool]

    def __init__(self, path, config: RecorderConfig | None = None, metadata: Mapping[str, Any] | None = None,
                 dbc_codec: Any = None):
        self.config = cfg = config or RecorderConfig()
        cfg.validate()
        stream = None
        if path is None:
            self.path: Path | None = None
        elif hasattr(path, "write"):
            self.path, stream = None, path
        else:
            self.path = Path(path)
        self.metadata = dict(metadata or {})
        self._epoch_ns = rt.clock_offset_ns()      # the best of a few bracketed reads (gateway.rt)
        #: why the backend is not the configured one (None if it is)
        self.writer_note: str | None = None
        args = (self.path, stream, cfg, self.metadata, dbc_codec, self._epoch_ns)
        try:
            backend = BACKENDS[cfg.writer](*args)
        except BackendUnavailable as exc:
            self.writer_note = str(exc)
            backend = BACKENDS[FALLBACK](*args)
        self._backend: RecorderBackend = backend
        #: the backend that runs: "process" or "thread"
        self.writer = backend.name
        #: the backend's: True if its writer runs as a thread of this process (the writer's long C
        #: calls -- zstd, file writes -- then hold the GIL the loop needs), False for the process
        self.shares_gil: bool = backend.shares_gil
        self.frame = backend.frame
        self.frame_raw = backend.frame_raw
        self.signals = backend.signals
        rate = cfg.state_rate_hz
        self.state = decimated_state(backend.push_state, int(round(1e9 / rate)) if rate else 0)
        self.stats = backend.stats
        self.event = backend.event
        self._lock = threading.Lock()
        self._started = False
        self._result: dict[str, Any] | None = None

    def now_ns(self) -> int:
        """Log-time clock: monotonic, anchored to the Unix epoch when the recorder was created.
        Use it for the log times the loop passes so that they share the frames' time base."""
        return self._epoch_ns + time.monotonic_ns()

    # -- what the backend is and has done -------------------------------------------------------
    @property
    def dropped(self) -> int:
        """Records refused by a full queue, and records lost because a write failed."""
        return self._backend.dropped

    @property
    def failed(self) -> bool:
        """True once the recording has failed: a write failed (disk full, I/O error, a segment that
        cannot be created) or the writer ended before close().  The loop reads it with its status
        frame; it never blocks."""
        return self._backend.failed

    @property
    def queue_depth(self) -> int:
        return self._backend.queue_depth

    frames_rx = _writer_stat("frames_rx")
    frames_tx = _writer_stat("frames_tx")
    n_signals = _writer_stat("n_signals")
    n_states = _writer_stat("n_states")
    n_stats = _writer_stat("n_stats")
    n_events = _writer_stat("n_events")
    records_written = _writer_stat("records_written")
    errors = _writer_stat("errors")

    @property
    def error(self) -> str | None:
        return self._backend.error

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer process (None with the writer thread or before start())."""
        return self._backend.writer_pid

    @property
    def sinks(self) -> list:
        """The live views (``host``, ``port``, ``url``, ``published``), when configured."""
        return self._backend.sinks

    @property
    def counters(self) -> dict[str, Any]:
        return self._backend.counters

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> Recorder:
        """Open the first file (errors raise here, in the caller) and start the writer (process or
        thread).  With the writer process this waits until the process has opened the file."""
        with self._lock:
            if not self._started:
                self._started = True
                self._backend.start()
        return self

    def next_file(self, path, metadata: Mapping[str, Any] | None = None) -> None:
        """Finish the current file and record on into a new one at ``path``, with the run metadata
        ``metadata`` (default: the current one): the next run of a session gets a recording of its
        own, while the writer and the live view carry on (a live view cannot rebind its port at
        once).  Call it between runs, from the thread that records, when nothing else records: it
        returns once everything recorded before it is in the old file.  A new file that cannot be
        created fails the recording (``failed``), as a failed write does."""
        with self._lock:
            if not self._started or self._result is not None:
                raise RuntimeError("next_file() needs a started, open recorder")
        if metadata is not None:
            self.metadata = dict(metadata)
        self.path = Path(path)
        self._backend.next_file(self.path, self.metadata)

    def close(self, timeout: float | None = 30.0) -> dict[str, Any]:
        """Stop accepting records, write what is queued, finish the file(s).  Returns the counters."""
        with self._lock:
            if self._result is None:
                self._started = True              # a closed recorder does not start again
                self._result = self._backend.close(timeout)
            return self._result

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Recorder", "BACKENDS", "FALLBACK"]
