"""Packed layouts and the bundles of arrays the compiled kernels take.

The compiled blocks address their parameters and state by integer offsets into flat
``float64`` vectors (no array views, so no reference counting in the per-sample path). A
layout is declared once as a :class:`typing.NamedTuple` whose defaults are the sizes of its
fields; :func:`packed` turns it into the same tuple holding each field's *offset*, plus the
total size. numba freezes a global tuple of ints into compile-time constants, so
``state[at + STATE.position]`` compiles to exactly what a hand-numbered constant would.

An assembly (the plant, the device controller) nests its blocks: a field of the assembly's
layout is sized by a block's whole layout, and the block's compiled functions take that
field's offset as their base (``p_at``, ``s_at``). Every layout packed is kept in
:data:`DECLARED`, so the tests can check all of them.

A kernel takes a *bundle*: a :class:`typing.NamedTuple` of the arrays (and integers) of one
scenario, unpacked once at the kernel's entry. :func:`stack_batch` stacks bundles into the
same NamedTuple of 2-D arrays for the batch kernels.

Examples
--------
>>> from typing import NamedTuple
>>> class CutterState(NamedTuple):
...     position: int = 1
...     target: int = 1
...     history: int = 3
>>> STATE, N_STATE = packed(CutterState)
>>> STATE.target, STATE.history, N_STATE
(1, 2, 5)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple, TypeVar

import numpy as np

L = TypeVar("L", bound=tuple[Any, ...])
B = TypeVar("B", bound=tuple[Any, ...])

DECLARED: dict[type, tuple[Any, int]] = {}
"""Every layout packed so far: its offsets and its size."""


def packed(layout: type[L]) -> tuple[L, int]:
    """The offsets of a layout declared as a NamedTuple of sizes, and its total size.

    Parameters
    ----------
    layout
        A :class:`typing.NamedTuple` class whose field defaults are the sizes.

    Returns
    -------
    offsets, size
        The same NamedTuple holding each field's offset, and the sum of the sizes.

    Raises
    ------
    TypeError
        When a field has no size, or a size is not a non-negative int.
    """
    fields: tuple[str, ...] = layout._fields  # type: ignore[attr-defined]
    sizes: dict[str, Any] = layout._field_defaults  # type: ignore[attr-defined]
    offsets: list[int] = []
    at = 0
    for name in fields:
        size = sizes.get(name)
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            raise TypeError(f"{layout.__name__}.{name}: size must be an int >= 0, got {size!r}")
        offsets.append(at)
        at += size
    make: Any = layout  # a NamedTuple class: its fields, not tuple's iterable
    result = make(*offsets)
    DECLARED[layout] = (result, at)
    return result, at


def field_names(layout: type[NamedTuple]) -> tuple[str, ...]:
    """The field names of a layout, in order (for instance the columns of a record).

    Parameters
    ----------
    layout
        A layout class.

    Returns
    -------
    tuple of str
        Its field names.
    """
    names: tuple[str, ...] = layout._fields
    return names


def span(layout: type[L], name: str) -> slice:
    """The slice of one field of a layout, for Python-side code that packs or reads a block.

    Parameters
    ----------
    layout
        A layout class.
    name
        One of its fields.

    Returns
    -------
    slice
        Where the field lies in a vector of the layout.

    Examples
    --------
    >>> from typing import NamedTuple
    >>> class Pair(NamedTuple):
    ...     head: int = 2
    ...     tail: int = 3
    >>> span(Pair, "tail")
    slice(2, 5, None)
    """
    offsets, _ = packed(layout)
    start = int(getattr(offsets, name))
    size: int = layout._field_defaults[name]  # type: ignore[attr-defined]
    return slice(start, start + size)


def stack_batch(bundles: Sequence[B]) -> B:
    """Stack bundles of one scenario each into one bundle of the batch kernels.

    Parameters
    ----------
    bundles
        NamedTuples of one class whose fields are 1-D or 2-D float arrays and ints.

    Returns
    -------
    bundle
        The same NamedTuple: each array field a C-contiguous array with one more leading
        dimension (one row per bundle; 1-D fields of different lengths, such as recorded head
        motions, zero-padded to the longest), each int field an ``int64`` array.

    Raises
    ------
    ValueError
        When ``bundles`` is empty.

    Examples
    --------
    >>> from typing import NamedTuple
    >>> class Run(NamedTuple):
    ...     samples: np.ndarray
    ...     seed: int
    >>> batch = stack_batch([Run(np.ones(2), 1), Run(np.ones(3), 2)])
    >>> batch.samples.tolist(), batch.seed.tolist()
    ([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]], [1, 2])
    """
    if not bundles:
        raise ValueError("stack_batch needs at least one bundle")
    first: Any = bundles[0]
    columns: dict[str, Any] = {}
    for name in first._fields:
        values = [getattr(bundle, name) for bundle in bundles]
        if not isinstance(values[0], np.ndarray):
            columns[name] = np.array(values, dtype=np.int64)
            continue
        shapes = {value.shape for value in values}
        if len(shapes) == 1:
            columns[name] = np.ascontiguousarray(np.stack(values))
            continue
        if any(value.ndim != 1 for value in values):
            raise ValueError(f"stack_batch: {name} has rows of different shapes {sorted(shapes)}")
        padded = np.zeros((len(values), max(len(value) for value in values)))
        for row, value in enumerate(values):
            padded[row, : len(value)] = value
        columns[name] = padded
    make: Any = type(first)
    result: B = make(**columns)
    return result
