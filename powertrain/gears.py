"""Gear number <-> clutch (solenoid) map of the 980G SII powershift transmission (thesis table 1).

Clutch 1 = reverse, 2 = forward (directional clutches); 3 = 4th, 4 = 3rd, 5 = 2nd, 6 = 1st (speed
clutches).  A gear is one directional plus one speed clutch.  Gear numbering is signed: +1..+4 forward,
-1..-4 reverse, 0 neutral.  Neutral is table 1 mode 11, clutch 3 alone (labelled "Neutral" there).

As in the thesis' off-line runs (section 10.1), a gear timeline is converted to on/off solenoid commands
directly: solenoid *k* energised <=> clutch *k* commanded on.
"""
from __future__ import annotations

from collections.abc import Iterable

from powertrain.signals import N_CLUTCHES

#: gear -> the clutches (1-based) that are commanded on
GEAR_CLUTCHES: dict[int, tuple[int, ...]] = {
    1: (2, 6), 2: (2, 5), 3: (2, 4), 4: (2, 3),
    -1: (1, 6), -2: (1, 5), -3: (1, 4), -4: (1, 3),
    0: (3,),
}

#: thesis table 1: mode number -> locked clutches (mode 15 = none locked)
MODE_CLUTCHES: dict[int, tuple[int, ...]] = {
    1: (1, 3), 2: (1, 4), 3: (1, 5), 4: (1, 6),
    5: (2, 3), 6: (2, 4), 7: (2, 5), 8: (2, 6),
    9: (1,), 10: (2,), 11: (3,), 12: (4,), 13: (5,), 14: (6,),
    15: (),
}

GEARS: tuple[int, ...] = tuple(range(-4, 5))


def gear_name(gear: int) -> str:
    """``1 -> '1F'``, ``-2 -> '2R'``, ``0 -> 'N'``."""
    gear = int(gear)
    if gear == 0:
        return "N"
    return f"{abs(gear)}{'F' if gear > 0 else 'R'}"


def gear_to_solenoids(gear: int) -> tuple[int, ...]:
    """The six on/off solenoid commands (solenoid_1..solenoid_6) for a signed gear -4..4."""
    try:
        return _GEAR_SOLENOIDS[gear]       # the ECM emulator asks every 10 ms tick: a table, derived below
    except (KeyError, TypeError):
        return _gear_to_solenoids(gear)


def _gear_to_solenoids(gear: int) -> tuple[int, ...]:
    g = int(gear)
    if g != gear or g not in GEAR_CLUTCHES:
        raise ValueError(f"gear must be an integer in -4..4, got {gear!r}")
    on = GEAR_CLUTCHES[g]
    return tuple(1 if k in on else 0 for k in range(1, N_CLUTCHES + 1))


_GEAR_SOLENOIDS: dict[int, tuple[int, ...]] = {g: _gear_to_solenoids(g) for g in GEARS}
_SOLENOIDS_GEAR = {bits: g for g, bits in _GEAR_SOLENOIDS.items()}


def _as_bits(solenoids: Iterable[float]) -> tuple[int, ...]:
    bits = tuple(1 if float(s) >= 0.5 else 0 for s in solenoids)
    if len(bits) != N_CLUTCHES:
        raise ValueError(f"expected {N_CLUTCHES} solenoid values, got {len(bits)}")
    return bits


def solenoids_to_gear(solenoids: Iterable[float], strict: bool = False) -> int:
    """The signed gear selected by six solenoid commands (values >= 0.5 count as on).

    Clutch 3 alone is neutral (0).  Any other combination that is not a gear (one clutch, none, or a
    tie-up) gives 0, or raises ``ValueError`` with ``strict=True``.
    """
    if isinstance(solenoids, (list, tuple)) and len(solenoids) == N_CLUTCHES:
        gear = _SOLENOIDS_GEAR.get(tuple(solenoids))    # six 0/1 values (the shift logic's list): no conversion
        if gear is not None:
            return gear
    bits = _as_bits(solenoids)
    gear = _SOLENOIDS_GEAR.get(bits)
    if gear is None:
        if strict:
            on = [k + 1 for k, b in enumerate(bits) if b]
            raise ValueError(f"solenoids {bits} (clutches {on or 'none'}) do not select a gear")
        return 0
    return gear


def solenoids_to_mode(solenoids: Iterable[float]) -> int:
    """Thesis table 1 mode 1..15 for the clutches commanded on, or 0 for a tie-up (not in table 1)."""
    on = tuple(k + 1 for k, b in enumerate(_as_bits(solenoids)) if b)
    for mode, clutches in MODE_CLUTCHES.items():
        if clutches == on:
            return mode
    return 0
