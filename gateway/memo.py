"""Bounded memos of pure functions on the frame path (the receiver's frame checks, the emulator's
encode and seal): the caller looks a key up itself (``memo.get(key)``, the hit path stays inline) and
on a miss stores the computed value with :func:`remember`."""
from __future__ import annotations

from typing import Any, TypeVar

V = TypeVar("V")


def remember(memo: dict[Any, V], key: Any, value: V, bound: int) -> V:
    """Store ``value`` under ``key`` and return it; a memo holding ``bound`` entries is emptied first,
    so a flood of distinct keys (random payloads) costs one clear per ``bound`` of them and the memory
    stays bounded."""
    if len(memo) >= bound:
        memo.clear()
    memo[key] = value
    return value
