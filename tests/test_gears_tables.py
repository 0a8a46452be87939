"""powertrain.gears: the table lookups (the ECM emulator's per-tick fast paths) give what the general paths give."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from powertrain import gears as G


@pytest.mark.parametrize("as_input", [list, tuple, lambda b: [float(x) for x in b], np.array, iter],
                         ids=["list", "tuple", "floats", "numpy", "iterator"])
def test_solenoids_to_gear_table_equals_the_general_path(as_input):
    for bits in itertools.product([0, 1], repeat=6):
        assert G.solenoids_to_gear(as_input(bits)) == G._SOLENOIDS_GEAR.get(G._as_bits(bits), 0), bits


@pytest.mark.parametrize("values", [[0.7, 0, 0, 0, 0, 1], [0.4, 1, 0, 0, 0, 1], [float("nan")] * 6,
                                    [-0.0, 1, 0, 0, 0, 1]])
def test_values_other_than_0_and_1_take_the_general_path(values):
    assert G.solenoids_to_gear(values) == G._SOLENOIDS_GEAR.get(G._as_bits(values), 0)


def test_a_wrong_count_is_still_refused():
    with pytest.raises(ValueError, match="expected 6 solenoid values"):
        G.solenoids_to_gear([1, 0, 0])


def test_gear_to_solenoids_table_equals_the_general_path():
    for g in G.GEARS:
        assert G.gear_to_solenoids(g) == G._gear_to_solenoids(g) == G.gear_to_solenoids(float(g))


@pytest.mark.parametrize("bad", [5, 1.5, "x", None, [1]])
def test_gear_to_solenoids_still_refuses_what_is_not_a_gear(bad):
    with pytest.raises((ValueError, TypeError)):
        G.gear_to_solenoids(bad)
