"""Packed layouts: a block's parameter or state vector declared once, as names and sizes.

The compiled blocks address their parameters and state by integer offsets into flat
``float64`` vectors (no array views, so no reference counting in the per-sample path). A
layout is declared once as a :class:`typing.NamedTuple` whose defaults are the sizes of its
fields; :func:`packed` turns it into the same tuple holding each field's *offset*, plus the
total size. numba freezes a global tuple of ints into compile-time constants, so
``state[at + STATE.position]`` compiles to exactly what a hand-numbered constant would.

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

from typing import Any, NamedTuple, TypeVar

L = TypeVar("L", bound=tuple[Any, ...])


def packed(layout: type[L]) -> tuple[L, int]:
    """The offsets of a layout declared as a NamedTuple of sizes, and its total size.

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
    return make(*offsets), at


def field_names(layout: type[NamedTuple]) -> tuple[str, ...]:
    """The field names of a layout, in order (for instance the columns of a record)."""
    names: tuple[str, ...] = layout._fields
    return names


def span(layout: type[L], name: str) -> slice:
    """The slice of one field of a layout, for Python-side code that packs or reads a block.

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
