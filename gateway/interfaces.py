"""What the gateway loop needs from its collaborators, as :class:`typing.Protocol` classes.

:class:`gateway.loop.Gateway` is handed everything it works with (the cantools ``tester.py`` and
python-can "internal API" way): a ``can.BusABC`` (never opened by the gateway), a model, an operator
source, a record sink and peers.  Each is duck-typed; the protocols below say what is called, so a
test double or a new implementation knows what to provide.  Nothing is probed at run time
(``hasattr``, ``is None``): a missing recorder is a :class:`NullRecorder`.

Must implement / may implement
------------------------------

:class:`ModelLike` (``powertrain.Model``)
    must: ``inputs`` and ``outputs``, 1-D float64 arrays indexed by ``powertrain.signals.IN`` /
    ``OUT``, the *same* array objects for the model's life (the loop binds them when it starts);
    ``step()``, one time step: reads ``inputs``, writes ``outputs`` in place.
    may: anything else (``reset``, ``state``, ...) is not used by the loop.

:class:`RecordSink` (``gateway.recording.Recorder``)
    must: ``shares_gil`` (True when the sink's writer is a thread of this process: the loop then
    shortens the GIL switch interval and takes the GIL back early before each deadline);
    ``now_ns()``, the sink's log-time base (epoch ns anchored to CLOCK_MONOTONIC); ``frame``,
    ``signals``, ``state``, ``stats``, ``event``, each O(1), never blocking, never raising, returning
    False when the record was dropped.  ``state`` is called every cycle: the sink decimates.
    ``failed`` (True once the recording has failed and records are being lost; read with each
    status frame, so it must be cheap and never block: it sets GatewayFaultFlags bit 3).
    may: ``close()`` and the rest of a recorder's API belong to whoever opened it; the loop does not
    call them.

:class:`OperatorSource` (``gateway.scenario_input.ScenarioOperator``, a test's ``Ops``)
    must: ``sample(t_s, op)``, fill the :class:`OperatorState` ``op`` for the cycle at ``t_s``
    (seconds since the loop's ``t0``); called once per cycle, must be O(1).
    may: ``applied``, ``duration_s``, ... are for the caller, not the loop.
    Without a source (``operator=None``) the controls come from the cab's frames on the bus.

:class:`Peer` (``gateway.ecm.EcmEmulator`` on the virtual bus)
    must: ``poll(now_ns)``, do whatever is due; called after each cycle's own work, in the loop's
    thread (no second thread competing for the GIL inside a cycle).
    may: ``start(t0_ns)``, ``summary()`` are for the caller (a peer starts itself on its first poll).

:class:`Waiter` (``gateway.rt.Waiter``, a test's fake clock)
    must: ``wait(deadline_ns)``, return at (or after) the absolute CLOCK_MONOTONIC deadline.
    may: ``describe() -> dict``, reported under ``realtime.wake`` in the summary.
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, cast, runtime_checkable

import can
import numpy as np
import numpy.typing as npt


class OperatorState:
    """The operator's controls, semantic values (``direction`` is ``"N"``, ``"F"`` or ``"R"``)."""

    __slots__ = ("direction", "upshift", "downshift", "auto_mode", "neutralizer", "parking_brake",
                 "left_brake_pct", "service_brake_pct", "accel_pct", "implement_torque_Nm", "grade_pct")

    def __init__(self) -> None:
        self.direction = "N"
        self.upshift = 0
        self.downshift = 0
        self.auto_mode = 0
        self.neutralizer = 0
        self.parking_brake = 0
        self.left_brake_pct = 0.0
        self.service_brake_pct = 0.0
        self.accel_pct = 0.0
        self.implement_torque_Nm = 0.0
        self.grade_pct = 0.0

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}


@runtime_checkable
class ModelLike(Protocol):
    inputs: npt.NDArray[np.float64]
    outputs: npt.NDArray[np.float64]

    def step(self) -> None: ...


class FloatView(Protocol):
    """A float64 array's elements by index as plain floats (:func:`float_view`)."""

    def __getitem__(self, i: int, /) -> float: ...

    def __setitem__(self, i: int, v: float, /) -> None: ...


def float_view(array: npt.NDArray[np.float64]) -> FloatView:
    """A :class:`ModelLike`'s ``inputs`` or ``outputs`` (1-D, C-contiguous float64) as a memoryview: the
    same buffer, read as Python floats and written as float64, at about half a numpy scalar access's
    cost (the loop reads and writes several per cycle; bind it once, the arrays live as long as the
    model)."""
    return cast(FloatView, memoryview(cast(Any, array)))


@runtime_checkable
class RecordSink(Protocol):
    shares_gil: bool   # True when the sink's writer runs as a thread of this process (holds the GIL in long C calls)

    @property
    def failed(self) -> bool: ...   # True once records are being lost because the sink failed (a write error)

    def now_ns(self) -> int: ...   # the sink's log-time base: epoch ns anchored to CLOCK_MONOTONIC

    def frame(self, msg: can.Message, direction: str = "rx", bus: str = "can0",
              log_time_ns: int | None = None) -> bool: ...

    def signals(self, message_name: str, log_time_ns: int, values: Sequence[float]) -> bool: ...

    def state(self, log_time_ns: int, outputs: Sequence[float]) -> bool: ...   # the sink decimates

    def stats(self, log_time_ns: int, values: Mapping[str, Any]) -> bool: ...

    def event(self, log_time_ns: int, kind: str, detail: Mapping[str, Any] | None = None) -> bool: ...


@runtime_checkable
class OperatorSource(Protocol):
    def sample(self, t_s: float, op: OperatorState) -> None: ...


@runtime_checkable
class Peer(Protocol):
    def poll(self, now_ns: int) -> None: ...


@runtime_checkable
class Waiter(Protocol):
    def wait(self, deadline_ns: int) -> object: ...


class SendCounts(Protocol):
    """What the status message reads of a sender (:class:`gateway.bus.SafeSender`): its failed sends."""

    failed: int


class NullRecorder:
    """A :class:`RecordSink` that records nothing (the loop's sink when no recorder is given).

    Its log-time base is the wall clock (``time.time_ns()``), which is what the loop's frame
    timestamps use without a recorder.  Every record call returns True (nothing to drop)."""

    __slots__ = ()
    shares_gil = False
    failed = False

    def now_ns(self) -> int:
        return time.time_ns()

    def frame(self, msg: can.Message, direction: str = "rx", bus: str = "can0",
              log_time_ns: int | None = None) -> bool:
        return True

    def signals(self, message_name: str, log_time_ns: int, values: Sequence[float]) -> bool:
        return True

    def state(self, log_time_ns: int, outputs: Sequence[float]) -> bool:
        return True

    def stats(self, log_time_ns: int, values: Mapping[str, Any]) -> bool:
        return True

    def event(self, log_time_ns: int, kind: str, detail: Mapping[str, Any] | None = None) -> bool:
        return True
