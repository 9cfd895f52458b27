"""What one ``hm_step`` costs at most: operations per mode, and stack from gcc's call graph.

**Operations** (:func:`worst_case_operations`): an abstract run of the same Python functions
the C is translated from, with the mode's parameter vector known and every state and reading
unknown. A condition that depends only on parameters and constants (a block switched off, a
filter's order, the number of harmonics) is decided as it will be in that mode; any other
``if`` costs its condition plus its dearer branch; a loop costs its iterations (known from the
parameters, else its fixed bound) times its body; an early return taken for certain ends the
count. The result is an upper bound over all inputs, per mode: arithmetic operations on
values not known in advance (index arithmetic on known offsets is folded, as the compiler
folds it), comparisons (``isfinite`` and ``isnan`` among them), libm calls, and loads and
stores of the parameter and state vectors.

**Stack** (:func:`stack_use`): gcc's ``-fcallgraph-info=su`` gives each function's frame and
the call edges; the deepest path from ``hm_step`` is the sum of the frames on it (no
recursion, so the graph is a tree of finite depth). The libm functions' own frames are not in
it and are listed by name. The same code runs every mode (the mode is a parameter), so the
stack is the same for every mode.
"""

from __future__ import annotations

import ast
import inspect
import math
import re
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion import compiled
from headmotion.codegen.translate import BOOL, LIBM, is_dispatcher


@dataclass
class Cost:
    """Operation counts (an upper bound, once summed over the worst path)."""

    arithmetic: int = 0
    comparisons: int = 0
    libm: int = 0
    loads: int = 0
    stores: int = 0

    def __add__(self, other: Cost) -> Cost:
        return Cost(
            self.arithmetic + other.arithmetic,
            self.comparisons + other.comparisons,
            self.libm + other.libm,
            self.loads + other.loads,
            self.stores + other.stores,
        )

    def times(self, n: int) -> Cost:
        """The cost ``n`` times over."""
        return Cost(*(n * v for v in self.as_tuple()))

    def as_tuple(self) -> tuple[int, ...]:
        """The counts, in field order."""
        return (self.arithmetic, self.comparisons, self.libm, self.loads, self.stores)

    @property
    def total(self) -> int:
        """Every operation counted."""
        return sum(self.as_tuple())


def dearer(a: Cost, b: Cost) -> Cost:
    """The more expensive of two costs, field by field (an upper bound of either)."""
    return Cost(*(max(x, y) for x, y in zip(a.as_tuple(), b.as_tuple(), strict=True)))


UNKNOWN = object()


class _Return(Exception):
    def __init__(self, cost: Cost) -> None:
        self.cost = cost


@dataclass
class _Frame:
    func: Callable[..., Any]
    env: dict[str, Any]
    arrays: dict[str, str]  # array parameter -> "p" (known values) or "s" (unknown)
    assigned: set[str] = field(default_factory=set)


class OperationCounter:
    """Count the worst-case operations of a compiled function for one parameter vector."""

    def __init__(self, params: NDArray[np.float64]) -> None:
        self.params = params

    # -- values ---------------------------------------------------------------------------
    def value(self, node: ast.expr, frame: _Frame) -> Any:
        """The value of ``node`` if it is known before the run, else :data:`UNKNOWN`."""
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in frame.env:
                return frame.env[node.id]
            if node.id in frame.assigned or node.id in frame.arrays:
                return UNKNOWN
            globals_ = frame.func.__globals__
            if node.id in globals_:
                return globals_[node.id]
            import builtins

            return getattr(builtins, node.id, UNKNOWN)
        if isinstance(node, ast.Attribute):
            base = self.value(node.value, frame)
            return getattr(base, node.attr, UNKNOWN) if base is not UNKNOWN else UNKNOWN
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name):
            index = self.value(node.slice, frame)
            if frame.arrays.get(node.value.id) == "p" and isinstance(index, int):
                return float(self.params[index])
            return UNKNOWN
        if isinstance(node, ast.BinOp):
            a, b = self.value(node.left, frame), self.value(node.right, frame)
            if a is UNKNOWN or b is UNKNOWN or not _numbers(a, b):
                return UNKNOWN
            ops = {
                ast.Add: lambda: a + b,
                ast.Sub: lambda: a - b,
                ast.Mult: lambda: a * b,
                ast.Div: lambda: a / b if b else UNKNOWN,
                ast.BitOr: lambda: a | b,
                ast.BitAnd: lambda: a & b,
            }
            op = ops.get(type(node.op))
            try:
                return op() if op else UNKNOWN
            except TypeError:
                return UNKNOWN
        if isinstance(node, ast.UnaryOp):
            a = self.value(node.operand, frame)
            if a is UNKNOWN:
                return UNKNOWN
            if isinstance(node.op, ast.Not):
                return not a
            if isinstance(node.op, ast.USub) and _numbers(a):
                return -a
            return UNKNOWN
        if isinstance(node, ast.Compare):
            values = [self.value(n, frame) for n in (node.left, *node.comparators)]
            if any(v is UNKNOWN for v in values) or not _numbers(*values):
                return UNKNOWN
            compare = {
                ast.Lt: lambda x, y: x < y,
                ast.LtE: lambda x, y: x <= y,
                ast.Gt: lambda x, y: x > y,
                ast.GtE: lambda x, y: x >= y,
                ast.Eq: lambda x, y: x == y,
                ast.NotEq: lambda x, y: x != y,
            }
            return all(
                compare[type(op)](x, y)
                for op, x, y in zip(node.ops, values, values[1:], strict=False)
            )
        if isinstance(node, ast.BoolOp):
            values = [self.value(v, frame) for v in node.values]
            if isinstance(node.op, ast.And):
                if any(v is not UNKNOWN and not v for v in values):
                    return False
                return UNKNOWN if UNKNOWN in values else all(values)
            if any(v is not UNKNOWN and v for v in values):
                return True
            return UNKNOWN if UNKNOWN in values else any(values)
        if isinstance(node, ast.Call):
            target = self.value(node.func, frame)
            args = [self.value(a, frame) for a in node.args]
            if target in (int, float) and len(args) == 1 and args[0] is not UNKNOWN:
                if isinstance(args[0], float) and not math.isfinite(args[0]):
                    return UNKNOWN
                return target(args[0])
            if target is compiled.bounded and UNKNOWN not in args:
                return min(args)
            return UNKNOWN
        return UNKNOWN

    # -- costs ----------------------------------------------------------------------------
    def expr_cost(self, node: ast.expr, frame: _Frame) -> Cost:
        """The operations evaluating ``node`` takes (0 for what is known before the run)."""
        if self.value(node, frame) is not UNKNOWN:
            return Cost()
        if isinstance(node, ast.Subscript):
            return self.expr_cost(node.slice, frame) + Cost(loads=1)
        if isinstance(node, ast.BinOp):
            own = Cost(arithmetic=1)
            return self.expr_cost(node.left, frame) + self.expr_cost(node.right, frame) + own
        if isinstance(node, ast.UnaryOp):
            own = Cost(arithmetic=1) if isinstance(node.op, ast.USub) else Cost()
            return self.expr_cost(node.operand, frame) + own
        if isinstance(node, ast.Compare):
            total = Cost(comparisons=len(node.ops))
            for n in (node.left, *node.comparators):
                total = total + self.expr_cost(n, frame)
            return total
        if isinstance(node, ast.BoolOp):
            total = Cost()
            for v in node.values:  # no short cut: every operand may run
                total = total + self.expr_cost(v, frame)
            return total
        if isinstance(node, ast.IfExp):
            return self.expr_cost(node.test, frame) + dearer(
                self.expr_cost(node.body, frame), self.expr_cost(node.orelse, frame)
            )
        if isinstance(node, ast.Call):
            return self.call_cost(node, frame)
        return Cost()

    def call_cost(self, node: ast.Call, frame: _Frame) -> Cost:
        target = self.value(node.func, frame)
        args_cost = Cost()
        for a in node.args:
            args_cost = args_cost + self.expr_cost(a, frame)
        for k in node.keywords:
            args_cost = args_cost + self.expr_cost(k.value, frame)
        if is_dispatcher(target) and target is not compiled.bounded:
            return args_cost + self.function(target, node, frame)
        if target in LIBM:  # isfinite and isnan are classifications (macros in C), not calls
            return args_cost + (Cost(comparisons=1) if LIBM[target][1] == BOOL else Cost(libm=1))
        if target in (min, max):
            return args_cost + Cost(comparisons=len(node.args) - 1)
        if target is abs:
            return args_cost + Cost(arithmetic=1)
        return args_cost  # int(), float(), bool(): a conversion

    def function(self, dispatcher: Any, call: ast.Call | None, caller: _Frame | None) -> Cost:
        """The worst case of one call, its known arguments bound."""
        func = dispatcher.py_func
        source = textwrap.dedent(inspect.getsource(func))
        node = ast.parse(source).body[0]
        assert isinstance(node, ast.FunctionDef)
        params = [a.arg for a in node.args.args]
        first_default = len(params) - len(node.args.defaults)
        defaults = dict(zip(params[first_default:], node.args.defaults, strict=True))
        env: dict[str, Any] = {}
        arrays: dict[str, str] = {}
        bound: dict[str, ast.expr] = {}
        if call is not None:
            bound.update(zip(params, call.args, strict=False))
            bound.update({k.arg: k.value for k in call.keywords if k.arg})
        for name in params:
            annotation = next(a.annotation for a in node.args.args if a.arg == name)
            is_array = annotation is not None and ast.unparse(annotation).startswith("NDArray")
            if is_array:
                given = bound.get(name)
                kind = "s"
                if caller is not None and isinstance(given, ast.Name):
                    kind = caller.arrays.get(given.id, "s")
                elif call is None and name == "p":
                    kind = "p"
                arrays[name] = kind
                continue
            if name in bound and caller is not None:
                env[name] = self.value(bound[name], caller)
            elif name in defaults:
                env[name] = ast.literal_eval(defaults[name])
            else:
                env[name] = UNKNOWN
        assigned = {
            n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)
        }
        frame = _Frame(func, env, arrays, assigned)
        try:
            return self.block(node.body, frame)
        except _Return as done:
            return done.cost

    def block(self, body: list[ast.stmt], frame: _Frame) -> Cost:
        total = Cost()
        for stmt in body:
            try:
                total = total + self.statement(stmt, frame)
            except _Return as done:
                raise _Return(total + done.cost) from None
        return total

    def statement(self, stmt: ast.stmt, frame: _Frame) -> Cost:
        if isinstance(stmt, ast.Expr):
            return self.expr_cost(stmt.value, frame)
        if isinstance(stmt, ast.Assign):
            cost = self.expr_cost(stmt.value, frame)
            for target in stmt.targets:
                cost = cost + self.bind(target, stmt.value, frame)
            return cost
        if isinstance(stmt, ast.AugAssign):
            value = ast.BinOp(left=_as_load(stmt.target), op=stmt.op, right=stmt.value)
            return self.expr_cost(value, frame) + self.bind(stmt.target, value, frame)
        if isinstance(stmt, ast.If):
            test = self.value(stmt.test, frame)
            if test is not UNKNOWN:
                return self.block(stmt.body if test else stmt.orelse, frame)
            cost = self.expr_cost(stmt.test, frame)
            branches = []
            for body in (stmt.body, stmt.orelse):
                branch = _Frame(frame.func, dict(frame.env), frame.arrays, frame.assigned)
                try:
                    branches.append(self.block(body, branch))
                except _Return as done:  # a return in one branch: the other may go on
                    branches.append(done.cost)
            for name in _assigned_in(stmt):
                frame.env[name] = UNKNOWN
            return cost + dearer(*branches)
        if isinstance(stmt, ast.For):
            assert isinstance(stmt.iter, ast.Call)
            stop = stmt.iter.args[-1]
            count = self.value(stop, frame)
            if count is UNKNOWN:
                assert isinstance(stop, ast.Call)  # bounded(count, LIMIT), else a constant
                count = self.value(stop.args[1], frame)
            start = self.value(stmt.iter.args[0], frame) if len(stmt.iter.args) == 2 else 0
            iterations = max(int(count) - int(start), 0)
            assert isinstance(stmt.target, ast.Name)
            for name in _assigned_in(stmt):
                frame.env[name] = UNKNOWN
            once = self.block(stmt.body, frame)
            return once.times(iterations) + Cost(comparisons=iterations, arithmetic=iterations)
        if isinstance(stmt, ast.Return):
            cost = self.expr_cost(stmt.value, frame) if stmt.value is not None else Cost()
            raise _Return(cost)
        return Cost()

    def bind(self, target: ast.expr, value: ast.expr, frame: _Frame) -> Cost:
        if isinstance(target, ast.Name):
            frame.env[target.id] = self.value(value, frame)
            return Cost()
        if isinstance(target, ast.Subscript):
            return self.expr_cost(target.slice, frame) + Cost(stores=1)
        if isinstance(target, ast.Tuple):
            values = value.elts if isinstance(value, ast.Tuple) else [None] * len(target.elts)
            for element, v in zip(target.elts, values, strict=True):
                if isinstance(element, ast.Name):
                    frame.env[element.id] = self.value(v, frame) if v is not None else UNKNOWN
            return Cost()
        return Cost()


def _numbers(*values: Any) -> bool:
    return all(isinstance(v, int | float | bool | np.integer | np.floating) for v in values)


def _as_load(target: ast.expr) -> ast.expr:
    if isinstance(target, ast.Name):
        return ast.Name(id=target.id, ctx=ast.Load())
    if isinstance(target, ast.Subscript):
        return ast.Subscript(value=target.value, slice=target.slice, ctx=ast.Load())
    return target


def _assigned_in(stmt: ast.stmt) -> set[str]:
    return {
        n.id for n in ast.walk(stmt) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)
    }


def worst_case_operations(entry: Any, params: NDArray[np.float64]) -> Cost:
    """The most operations one call of ``entry(p, s)`` can take with parameters ``params``.

    Parameters
    ----------
    entry
        A compiled function whose first two parameters are the parameter and state vectors
        (``controller_sample``).
    params
        The parameter vector (one mode's).

    Returns
    -------
    Cost
        The upper bound, by kind of operation.
    """
    return OperationCounter(params).function(entry, None, None)


@dataclass(frozen=True)
class StackUse:
    """The deepest stack of ``hm_step``: bytes, the path, and the libm functions it calls."""

    bytes: int
    path: tuple[str, ...]
    libm: tuple[str, ...]


def stack_use(callgraph: Path, root: str = "hm_step") -> StackUse:
    """The deepest stack from ``root`` in gcc's ``-fcallgraph-info=su`` output.

    Parameters
    ----------
    callgraph
        The ``.ci`` file gcc wrote.
    root
        The entry point.

    Returns
    -------
    StackUse
        Its worst case (frames summed along the deepest path; libm's own frames excluded).

    Raises
    ------
    ValueError
        When a frame is dynamic or unbounded, or the graph has a cycle.
    """
    text = callgraph.read_text()
    frames: dict[str, int] = {}
    external: set[str] = set()
    for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
        found = re.search(r"(\d+) bytes \((\w+)\)", label)
        if found is None:
            external.add(title)
            continue
        if found.group(2) != "static":
            raise ValueError(f"{title}: stack frame is {found.group(2)}")
        frames[title] = int(found.group(1))
    edges: dict[str, set[str]] = {}
    for source, target in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
        edges.setdefault(source, set()).add(target)

    def deepest(node: str, seen: tuple[str, ...]) -> tuple[int, tuple[str, ...]]:
        if node in seen:
            raise ValueError(f"recursion: {' -> '.join((*seen, node))}")
        if node in external:
            return 0, ()
        best: tuple[int, tuple[str, ...]] = (0, ())
        for callee in edges.get(node, ()):
            depth, path = deepest(callee, (*seen, node))
            best = max(best, (depth, path))
        return frames[node] + best[0], (node, *best[1])

    total, path = deepest(root, ())
    reached: set[str] = set()
    visited = {root}
    stack = [root]
    while stack:
        node = stack.pop()
        for callee in edges.get(node, ()):
            if callee in external:
                reached.add(callee.split(":")[-1])
            elif callee not in visited:
                visited.add(callee)
                stack.append(callee)
    return StackUse(total, tuple(p.split(":")[-1] for p in path), tuple(sorted(reached)))
