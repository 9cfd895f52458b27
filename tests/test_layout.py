"""Packed layouts: offsets from declared sizes, and the IR the clean-up pass leaves."""

from __future__ import annotations

import io
import re
from typing import NamedTuple

import numpy as np
import pytest
from numba import njit

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.layout import packed, span
from headmotion.plant.head import sine
from headmotion.sim import kernel
from headmotion.sim.scenario import build_scenario


class Example(NamedTuple):
    first: int = 1
    block: int = 4
    empty: int = 0
    last: int = 1


def test_offsets_follow_the_sizes() -> None:
    offsets, size = packed(Example)
    assert offsets == Example(first=0, block=1, empty=5, last=5)
    assert size == 6
    assert span(Example, "block") == slice(1, 5)


@pytest.mark.parametrize("size", [-1, 1.5, True])
def test_a_size_that_is_not_a_count_is_rejected(size) -> None:
    class Broken(NamedTuple):
        fine: int = 1
        bad: int = size

    with pytest.raises(TypeError, match=r"Broken.bad: size must be an int >= 0"):
        packed(Broken)


def test_a_field_without_a_size_is_rejected() -> None:
    class Unsized(NamedTuple):
        missing: int

    with pytest.raises(TypeError, match=r"Unsized.missing: size must be an int >= 0"):
        packed(Unsized)


def test_numba_folds_the_offsets_into_constants() -> None:
    offsets, _ = packed(Example)

    @njit
    def write(state):
        state[offsets.last] = 7.0

    state = np.zeros(6)
    write(state)
    assert state[5] == 7.0


def array_copies(dispatcher) -> int:
    """Array-to-array bindings in the typed IR of the kernel, compiled by ``dispatcher``."""
    arrays = build_scenario(load_config(), Mode.FORCE_DOB, sine(0.1, 1.0))
    dispatcher(
        arrays.control_p,
        arrays.control_s.copy(),
        arrays.plant_p,
        arrays.plant_s.copy(),
        arrays.head_p,
        arrays.head_samples,
        arrays.mode,
        10,
        arrays.seed,
        0,
        np.zeros(kernel.N_METRICS),
        np.zeros((0, kernel.N_RECORD)),
        1,
    )
    text = io.StringIO()
    dispatcher.inspect_types(file=text)
    return len(re.findall(r"^\s*#\s+\S+ = \S+\s+:: array", text.getvalue(), re.MULTILINE))


def test_the_clean_up_pass_leaves_no_array_copies_in_the_kernel() -> None:
    """The speed fix of issue 7, checked on the typed IR rather than by timing: numba's
    inlining binds each block's array arguments to new variables, each an NRT reference count
    in the loop; the clean-up pass (headmotion.compiled) must remove every one of them."""
    assert array_copies(njit(error_model="numpy")(kernel.run_scenario.py_func)) > 10
    assert array_copies(kernel.run_scenario) == 0
