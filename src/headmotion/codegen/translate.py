"""C99 from the numba per-sample functions: a translator over their Python source.

The device controller's compiled functions are written in a small subset of Python: float64
vectors addressed by integer offsets, scalar locals, ``if``/``elif``, ``for`` over a
``range``, calls of other compiled functions, a few ``math`` functions. This module reads
each function's own source (``dispatcher.py_func``), resolves the module constants and the
layout offsets through the function's globals, infers each local's type (``double``,
``int64_t`` or ``bool``, unified the way numba unifies them), and writes one ``static`` C
function per Python function, callees first.

What it refuses, with the function and the line: any construct outside the subset (``while``,
``//``, ``%``, lists, strings, calls of anything but a compiled function, a few builtins and
the ``math``/``numpy`` functions of a freestanding libm), a loop whose bound is not a constant
or :func:`headmotion.compiled.bounded`, and recursion. The rules and how to extend them are in
docs/codegen.md.

Semantics kept bit for bit with numba's lowering (with ``-ffp-contract=off``):

* ``min``/``max`` reduce left to right as numba does (``max(a, b)`` is ``b > a ? b : a``,
  so a NaN second argument loses, as in Python);
* ``x ** n`` for an integer literal ``n >= 0`` is numba's unrolled square-and-multiply;
* ``int(x)`` truncates (``fptosi``); ``/`` is always a float division;
* ``a < b < c`` is ``a < b && b < c`` (the middle operand must be free of calls);
* a function returning a tuple writes it through out-parameters.
"""

from __future__ import annotations

import ast
import inspect
import math
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from headmotion import compiled
from headmotion.errors import UserError

DOUBLE, INT, BOOL, ARRAY = "double", "int64_t", "bool", "array"
_RANK = {BOOL: 0, INT: 1, DOUBLE: 2}

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while bool true false NAN INFINITY".split()
)

LIBM: dict[Any, tuple[str, str]] = {
    # function -> (C name, result type); all of them in any freestanding libm
    math.sqrt: ("sqrt", DOUBLE),
    np.sqrt: ("sqrt", DOUBLE),
    math.cos: ("cos", DOUBLE),
    np.cos: ("cos", DOUBLE),
    math.sin: ("sin", DOUBLE),
    np.sin: ("sin", DOUBLE),
    math.exp: ("exp", DOUBLE),
    np.exp: ("exp", DOUBLE),
    math.fabs: ("fabs", DOUBLE),
    np.fabs: ("fabs", DOUBLE),
    math.isfinite: ("isfinite", BOOL),
    np.isfinite: ("isfinite", BOOL),
    math.isnan: ("isnan", BOOL),
    np.isnan: ("isnan", BOOL),
}


class UnsupportedConstruct(UserError):
    """A construct the C generator does not translate: names the function, file and line."""


def unify(a: str, b: str) -> str:
    """The type two values of types ``a`` and ``b`` share (numba's scalar unification)."""
    if a == ARRAY or b == ARRAY:
        if a != b:
            raise TypeError(f"cannot unify {a} and {b}")
        return a
    return a if _RANK[a] >= _RANK[b] else b


def is_dispatcher(value: Any) -> bool:
    """Whether ``value`` is a numba-compiled function (it has its Python source)."""
    return hasattr(value, "py_func") and hasattr(value, "targetoptions")


def c_name(func: Callable[..., Any]) -> str:
    """The C name of a compiled function: ``hm_<module>_<name>``."""
    module = func.__module__.rsplit(".", 1)[-1]
    return f"hm_{module}_{func.__name__}"


def c_double(value: float) -> str:
    """A double literal that reads back exactly."""
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    text = repr(float(value))
    if "e" not in text and "." not in text:
        text += ".0"
    return f"({text})" if text.startswith("-") else text


def c_int(value: int) -> str:
    """An int64 literal."""
    text = f"INT64_C({value})" if abs(value) >= 2**31 else str(value)
    return f"({text})" if value < 0 else text


@dataclass
class Signature:
    """A translated function's interface."""

    name: str
    params: list[tuple[str, str, Any]]  # name, type, default (inspect.Parameter.empty)
    returns: str | tuple[str, ...] | None
    written: set[str] = field(default_factory=set)  # array parameters the function writes
    inline: bool = False


@dataclass
class Translated:
    """One C function: its signature and its text."""

    signature: Signature
    code: str
    func: Callable[..., Any]
    line: int
    path: str


class Translator:
    """Translate compiled functions and everything they call, callees first."""

    def __init__(self) -> None:
        self.done: dict[Callable[..., Any], Translated] = {}
        self.order: list[Translated] = []
        self._active: list[Callable[..., Any]] = []

    def translate(self, dispatcher: Any) -> Translated:
        """The C of ``dispatcher`` (and, before it in :attr:`order`, of its callees).

        Parameters
        ----------
        dispatcher
            A numba-compiled function.

        Returns
        -------
        Translated
            Its C function.

        Raises
        ------
        UnsupportedConstruct
            For a construct outside the subset, or recursion.
        """
        func = dispatcher.py_func
        if func in self.done:
            return self.done[func]
        if func in self._active:
            chain = " -> ".join(f.__qualname__ for f in [*self._active, func])
            raise UnsupportedConstruct(f"recursion is not allowed in the exported C: {chain}")
        self._active.append(func)
        try:
            translated = _FunctionTranslator(self, dispatcher).run()
        finally:
            self._active.pop()
        self.done[func] = translated
        self.order.append(translated)
        return translated


class _Alias:
    """A local bound once to a module constant (``P, S = PARAMS, STATE``)."""

    def __init__(self, value: Any) -> None:
        self.value = value


class _NotConstant(Exception):
    pass


class _FunctionTranslator:
    def __init__(self, translator: Translator, dispatcher: Any) -> None:
        self.translator = translator
        self.dispatcher = dispatcher
        self.func = dispatcher.py_func
        self.globals = self.func.__globals__
        lines, self.first_line = inspect.getsourcelines(self.func)
        self.path = inspect.getsourcefile(self.func) or "?"
        tree = ast.parse(textwrap.dedent("".join(lines)))
        node = tree.body[0]
        assert isinstance(node, ast.FunctionDef)
        self.node = node
        self.locals: dict[str, str] = {}
        self.aliases: dict[str, Any] = {}
        self.temp = 0
        self.reads: set[str] = set()
        self.param_types: dict[str, str] = {}
        self.inferring = False
        self.assigned = {
            n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)
        }

    # -- errors ---------------------------------------------------------------------------
    def fail(self, node: ast.AST, what: str) -> UnsupportedConstruct:
        line = self.first_line + getattr(node, "lineno", 1) - 1
        return UnsupportedConstruct(
            f"{self.path}:{line}: {self.func.__module__}.{self.func.__qualname__}: {what} "
            "is not supported by the C generator (docs/codegen.md)"
        )

    # -- signature ------------------------------------------------------------------------
    def annotation_type(self, node: ast.expr | None, where: ast.AST) -> str:
        text = ast.unparse(node) if node is not None else ""
        if text.startswith("NDArray"):
            return ARRAY
        if text in ("float", "int", "bool"):
            return {"float": DOUBLE, "int": INT, "bool": BOOL}[text]
        raise self.fail(where, f"the annotation {text or '(none)'!r}")

    def signature(self) -> Signature:
        args = self.node.args
        if args.vararg or args.kwarg or args.kwonlyargs or args.posonlyargs:
            raise self.fail(self.node, "*args, **kwargs or keyword-only parameters")
        defaults: list[Any] = [inspect.Parameter.empty] * (len(args.args) - len(args.defaults))
        for default in args.defaults:
            try:
                defaults.append(self.constant(default))
            except _NotConstant:
                raise self.fail(default, "a default that is not a constant") from None
        params = [
            (arg.arg, self.annotation_type(arg.annotation, arg), default)
            for arg, default in zip(args.args, defaults, strict=True)
        ]
        returns_text = ast.unparse(self.node.returns) if self.node.returns else "None"
        returns: str | tuple[str, ...] | None
        if returns_text == "None":
            returns = None
        elif returns_text.startswith("tuple["):
            assert isinstance(self.node.returns, ast.Subscript)
            elements = self.node.returns.slice
            items = elements.elts if isinstance(elements, ast.Tuple) else [elements]
            returns = tuple(self.annotation_type(item, self.node) for item in items)
        else:
            returns = self.annotation_type(self.node.returns, self.node)
        inline = self.dispatcher.targetoptions.get("inline") == "always"
        return Signature(c_name(self.func), params, returns, inline=inline)

    # -- constants ------------------------------------------------------------------------
    def constant(self, node: ast.expr) -> Any:
        """The value of an expression made of literals, module constants and aliases."""
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in self.aliases:
                return self.aliases[node.id]
            if node.id in self.assigned or node.id in self.param_types:
                raise _NotConstant
            if node.id in self.globals:
                return self.globals[node.id]
            import builtins

            if hasattr(builtins, node.id):
                return getattr(builtins, node.id)
            raise _NotConstant
        if isinstance(node, ast.Attribute):
            base = self.constant(node.value)
            if not hasattr(base, node.attr):
                raise _NotConstant
            return getattr(base, node.attr)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            value = self.constant(node.operand)
            if isinstance(value, int | float) and not isinstance(value, bool):
                return -value
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add | ast.Sub | ast.Mult):
            left, right = self.constant(node.left), self.constant(node.right)
            if all(isinstance(v, int) and not isinstance(v, bool) for v in (left, right)):
                if isinstance(node.op, ast.Add):
                    return left + right
                if isinstance(node.op, ast.Sub):
                    return left - right
                return left * right
        raise _NotConstant

    def scalar_constant(self, node: ast.expr) -> tuple[str, str] | None:
        """A number (or bool) constant as C, or None when ``node`` is not one."""
        try:
            value = self.constant(node)
        except _NotConstant:
            return None
        comment = ""
        if not isinstance(node, ast.Constant):
            comment = f" /* {ast.unparse(node)} */"
        if isinstance(value, bool | np.bool_):
            return ("true" if value else "false"), BOOL
        if isinstance(value, int | np.integer):
            return c_int(int(value)) + comment, INT
        if isinstance(value, float | np.floating):
            return c_double(float(value)) + comment, DOUBLE
        return None

    # -- types ----------------------------------------------------------------------------
    def infer_locals(self, body: list[ast.stmt]) -> None:
        assignments: list[tuple[str, Callable[[], str]]] = []

        def visit(statements: list[ast.stmt]) -> None:
            for stmt in statements:
                if isinstance(stmt, ast.Assign):
                    for target in stmt.targets:
                        bind(target, stmt.value, stmt)
                elif isinstance(stmt, ast.AugAssign) and isinstance(stmt.target, ast.Name):
                    name, expr = stmt.target.id, ast.BinOp(stmt.target, stmt.op, stmt.value)
                    assignments.append((name, partial(self.expr_type, expr)))
                elif isinstance(stmt, ast.For):
                    if not isinstance(stmt.target, ast.Name):
                        raise self.fail(stmt, "a loop target that is not a name")
                    assignments.append((stmt.target.id, partial(str, INT)))
                    visit(stmt.body)
                    if stmt.orelse:
                        raise self.fail(stmt, "for ... else")
                elif isinstance(stmt, ast.If):
                    visit(stmt.body)
                    visit(stmt.orelse)

        def bind(target: ast.expr, value: ast.expr, stmt: ast.stmt) -> None:
            if isinstance(target, ast.Name):
                assignments.append((target.id, partial(self.expr_type, value)))
            elif isinstance(target, ast.Tuple):
                if isinstance(value, ast.Tuple) and len(value.elts) == len(target.elts):
                    for t, v in zip(target.elts, value.elts, strict=True):
                        bind(t, v, stmt)
                elif isinstance(value, ast.Call):
                    for index, t in enumerate(target.elts):
                        if not isinstance(t, ast.Name):
                            raise self.fail(stmt, "unpacking a call into a non-name")
                        assignments.append((t.id, partial(self.returned_type, value, index)))
                else:
                    raise self.fail(stmt, "this tuple assignment")

        visit(body)
        # aliases: names bound once, to a constant that is not a plain number
        counts: dict[str, int] = {}
        for name, _ in assignments:
            counts[name] = counts.get(name, 0) + 1
        for stmt in ast.walk(ast.Module(body=body, type_ignores=[])):
            if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                targets = stmt.targets[0]
                pairs: list[tuple[ast.expr, ast.expr]] = []
                if isinstance(targets, ast.Tuple) and isinstance(stmt.value, ast.Tuple):
                    pairs = list(zip(targets.elts, stmt.value.elts, strict=False))
                else:
                    pairs = [(targets, stmt.value)]
                for target, value in pairs:
                    if isinstance(target, ast.Name) and counts.get(target.id) == 1:
                        try:
                            constant = self.constant(value)
                        except _NotConstant:
                            continue
                        if not isinstance(value, ast.Constant):
                            self.aliases[target.id] = constant
        pending = [(n, f) for n, f in assignments if n not in self.aliases]
        for _ in range(20):
            changed = False
            for name, infer in pending:
                try:
                    kind = infer()
                except _Unknown:
                    continue
                old = self.locals.get(name)
                if name in self.param_types:
                    continue
                new = kind if old is None else unify(old, kind)
                if new != old:
                    self.locals[name] = new
                    changed = True
            if not changed:
                break
        for name, infer in pending:
            if name not in self.locals and name not in self.param_types:
                try:
                    infer()
                except _Unknown as unknown:
                    raise self.fail(body[0], f"the name {unknown.args[0]!r}") from None

    def expr_type(self, node: ast.expr) -> str:
        return self.expr(node)[1]

    def returned_type(self, node: ast.Call, index: int) -> str:
        return self.call_returns(node)[index]

    def call_returns(self, node: ast.Call) -> tuple[str, ...]:
        target = self.callee(node)
        if not isinstance(target, Translated):
            raise self.fail(node, "unpacking a call that returns no tuple")
        returns = target.signature.returns
        if not isinstance(returns, tuple):
            raise self.fail(node, "unpacking a call that returns no tuple")
        return returns

    # -- expressions ----------------------------------------------------------------------
    def name_type(self, name: str, node: ast.AST) -> str:
        if name in self.param_types:
            return self.param_types[name]
        if name in self.locals:
            return self.locals[name]
        if self.inferring:
            raise _Unknown(name)
        raise self.fail(node, f"the name {name!r} (not a local, a parameter or a number)")

    def var(self, name: str) -> str:
        return f"{name}_" if name in C_KEYWORDS else name

    def as_bool(self, code: str, kind: str) -> str:
        if kind == BOOL:
            return code
        if kind == INT:
            return f"({code} != 0)"
        if kind == DOUBLE:
            return f"({code} != 0.0)"
        raise TypeError(kind)

    def cast(self, code: str, kind: str, to: str) -> str:
        if kind == to:
            return code
        if to == BOOL:
            return self.as_bool(code, kind)
        return f"(({to})({code}))"

    def expr(self, node: ast.expr) -> tuple[str, str]:
        constant = self.scalar_constant(node)
        if constant is not None:
            return constant
        if isinstance(node, ast.Name):
            kind = self.name_type(node.id, node)
            self.reads.add(node.id)
            return self.var(node.id), kind
        if isinstance(node, ast.Subscript):
            if not isinstance(node.value, ast.Name) or self.name_type(node.value.id, node) != (
                ARRAY
            ):
                raise self.fail(node, "indexing anything but an array parameter")
            index, kind = self.expr(node.slice)
            if kind not in (INT, BOOL):
                raise self.fail(node, "a non-integer index")
            self.reads.add(node.value.id)
            return f"{self.var(node.value.id)}[{index}]", DOUBLE
        if isinstance(node, ast.BinOp):
            return self.binop(node)
        if isinstance(node, ast.UnaryOp):
            code, kind = self.expr(node.operand)
            if isinstance(node.op, ast.Not):
                return f"(!{self.as_bool(code, kind)})", BOOL
            if isinstance(node.op, ast.USub):
                kind = INT if kind == BOOL else kind
                return f"(-{self.cast(code, BOOL if kind == BOOL else kind, kind)})", kind
            if isinstance(node.op, ast.UAdd):
                return code, kind
            if isinstance(node.op, ast.Invert) and kind in (INT, BOOL):
                return f"(~{self.cast(code, kind, INT)})", INT
            raise self.fail(node, f"the operator {type(node.op).__name__}")
        if isinstance(node, ast.BoolOp):
            joiner = " && " if isinstance(node.op, ast.And) else " || "
            parts = [self.as_bool(*self.expr(value)) for value in node.values]
            return "(" + joiner.join(parts) + ")", BOOL
        if isinstance(node, ast.Compare):
            return self.compare(node)
        if isinstance(node, ast.IfExp):
            test = self.as_bool(*self.expr(node.test))
            (a, ka), (b, kb) = self.expr(node.body), self.expr(node.orelse)
            kind = unify(ka, kb)
            return f"({test} ? {self.cast(a, ka, kind)} : {self.cast(b, kb, kind)})", kind
        if isinstance(node, ast.Call):
            code, returned = self.call(node)
            if returned is None or isinstance(returned, tuple):
                raise self.fail(node, "using the value of a call that returns none or a tuple")
            return code, returned
        raise self.fail(node, f"the expression {ast.unparse(node)!r}")

    def binop(self, node: ast.BinOp) -> tuple[str, str]:
        (a, ka), (b, kb) = self.expr(node.left), self.expr(node.right)
        op = node.op
        if isinstance(op, ast.Add | ast.Sub | ast.Mult):
            symbol = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*"}[type(op)]
            kind = DOUBLE if DOUBLE in (ka, kb) else INT
            return f"({self.cast(a, ka, kind)} {symbol} {self.cast(b, kb, kind)})", kind
        if isinstance(op, ast.Div):
            return f"({self.cast(a, ka, DOUBLE)} / {self.cast(b, kb, DOUBLE)})", DOUBLE
        if isinstance(op, ast.BitOr | ast.BitAnd | ast.BitXor | ast.LShift | ast.RShift):
            if DOUBLE in (ka, kb):
                raise self.fail(node, "a bit operation on a float")
            bit = {ast.BitOr: "|", ast.BitAnd: "&", ast.BitXor: "^"}.get(type(op))
            if bit is None:
                raise self.fail(node, "a shift (numba's and C's differ past the width)")
            return f"({self.cast(a, ka, INT)} {bit} {self.cast(b, kb, INT)})", INT
        if isinstance(op, ast.Pow):
            try:
                exponent = self.constant(node.right)
            except _NotConstant:
                exponent = None
            if isinstance(exponent, int) and not isinstance(exponent, bool) and exponent >= 0:
                kind = INT if ka in (INT, BOOL) else DOUBLE
                return self.static_power(self.cast(a, ka, kind), exponent, kind), kind
            return f"pow({self.cast(a, ka, DOUBLE)}, {self.cast(b, kb, DOUBLE)})", DOUBLE
        raise self.fail(node, f"the operator {type(op).__name__}")

    def static_power(self, base: str, exponent: int, kind: str) -> str:
        """numba's unrolled ``x ** n`` (square and multiply; ``1 * x`` is exact)."""
        if exponent == 0:
            return "1.0" if kind == DOUBLE else "1"
        result: str | None = None
        value = base
        while exponent:
            if exponent & 1:
                result = value if result is None else f"({result} * {value})"
            exponent >>= 1
            if exponent:
                value = f"({value} * {value})"
        assert result is not None
        return result

    def compare(self, node: ast.Compare) -> tuple[str, str]:
        symbols = {
            ast.Lt: "<",
            ast.LtE: "<=",
            ast.Gt: ">",
            ast.GtE: ">=",
            ast.Eq: "==",
            ast.NotEq: "!=",
        }
        operands = [node.left, *node.comparators]
        for middle in operands[1:-1]:
            if any(isinstance(n, ast.Call) for n in ast.walk(middle)):
                raise self.fail(node, "a chained comparison with a call in the middle")
        parts = []
        for left, op, right in zip(operands, node.ops, operands[1:], strict=False):
            symbol = symbols.get(type(op))
            if symbol is None:
                raise self.fail(node, f"the comparison {type(op).__name__}")
            (a, ka), (b, kb) = self.expr(left), self.expr(right)
            kind = unify(INT if ka == BOOL else ka, INT if kb == BOOL else kb)
            parts.append(f"({self.cast(a, ka, kind)} {symbol} {self.cast(b, kb, kind)})")
        return ("(" + " && ".join(parts) + ")" if len(parts) > 1 else parts[0]), BOOL

    def callee(self, node: ast.Call) -> Any:
        try:
            target = self.constant(node.func)
        except _NotConstant:
            raise self.fail(node, f"calling {ast.unparse(node.func)!r}") from None
        if target is compiled.bounded:
            return target
        if is_dispatcher(target):
            return self.translator.translate(target)
        return target

    def call(self, node: ast.Call) -> tuple[str, str | tuple[str, ...] | None]:
        target = self.callee(node)
        if isinstance(target, Translated):
            return self.user_call(node, target, [])
        if target is compiled.bounded:
            raise self.fail(node, "bounded() outside a for loop's range()")
        if node.keywords:
            raise self.fail(node, "keyword arguments to a builtin")
        args = [self.expr(arg) for arg in node.args]
        if target in LIBM:
            name, kind = LIBM[target]
            return f"{name}({', '.join(self.cast(c, k, DOUBLE) for c, k in args)})", kind
        if target is abs and len(args) == 1:
            code, kind = args[0]
            if kind == DOUBLE:
                return f"fabs({code})", DOUBLE
            code = self.cast(code, kind, INT)
            return f"({code} < 0 ? -{code} : {code})", INT
        if target in (min, max) and len(args) >= 2:
            helper = "hm_max" if target is max else "hm_min"
            acc, acc_kind = args[0]
            for code, kind in args[1:]:
                # numba: acc = (value OP acc) ? value : acc, in the unified type
                unified = unify(acc_kind, kind)
                suffix = "f" if unified == DOUBLE else "i"
                wide = DOUBLE if unified == DOUBLE else INT
                left, right = self.cast(acc, acc_kind, wide), self.cast(code, kind, wide)
                acc = f"{helper}_{suffix}({left}, {right})"
                acc_kind = wide
            return acc, acc_kind
        if target is int and len(args) == 1:
            return self.cast(args[0][0], args[0][1], INT), INT
        if target is float and len(args) == 1:
            return self.cast(args[0][0], args[0][1], DOUBLE), DOUBLE
        if target is bool and len(args) == 1:
            return self.as_bool(*args[0]), BOOL
        raise self.fail(node, f"calling {ast.unparse(node.func)!r}")

    def bind_args(self, node: ast.Call, target: Translated) -> list[tuple[str, ast.expr | Any]]:
        params = target.signature.params
        bound: dict[str, ast.expr | Any] = {}
        if len(node.args) > len(params):
            raise self.fail(node, "too many arguments")
        for (name, _, _), arg in zip(params, node.args, strict=False):
            bound[name] = arg
        for keyword in node.keywords:
            if keyword.arg is None or keyword.arg in bound:
                raise self.fail(node, "this keyword argument")
            bound[keyword.arg] = keyword.value
        result = []
        for name, _, default in params:
            if name in bound:
                result.append((name, bound[name]))
            elif default is not inspect.Parameter.empty:
                result.append((name, _Default(default)))
            else:
                raise self.fail(node, f"a call without the argument {name!r}")
        return result

    def user_call(
        self, node: ast.Call, target: Translated, outs: list[str]
    ) -> tuple[str, str | tuple[str, ...] | None]:
        codes = []
        types = {name: kind for name, kind, _ in target.signature.params}
        for name, arg in self.bind_args(node, target):
            kind = types[name]
            if isinstance(arg, _Default):
                value = arg.value
                code, vkind = (
                    (c_double(value), DOUBLE) if isinstance(value, float) else (c_int(value), INT)
                )
                if isinstance(value, bool):
                    code, vkind = ("true" if value else "false"), BOOL
            elif kind == ARRAY:
                if not isinstance(arg, ast.Name) or self.name_type(arg.id, arg) != ARRAY:
                    raise self.fail(node, "an array argument that is not an array parameter")
                if name in target.signature.written:
                    self.written.add(arg.id)
                self.reads.add(arg.id)
                codes.append(self.var(arg.id))
                continue
            else:
                code, vkind = self.expr(arg)
            codes.append(self.cast(code, vkind, kind))
        codes.extend(outs)
        return f"{target.signature.name}({', '.join(codes)})", target.signature.returns

    # -- statements -----------------------------------------------------------------------
    def assign_to(self, target: ast.expr, code: str, kind: str, stmt: ast.stmt) -> str:
        if isinstance(target, ast.Name):
            if target.id in self.aliases:
                return ""  # a constant alias: nothing to store
            to = self.name_type(target.id, target)
            if to == ARRAY:
                raise self.fail(stmt, "rebinding an array")
            return f"{self.var(target.id)} = {self.cast(code, kind, to)};"
        if isinstance(target, ast.Subscript):
            location, _ = self.expr(target)
            assert isinstance(target.value, ast.Name)
            self.written.add(target.value.id)
            return f"{location} = {self.cast(code, kind, DOUBLE)};"
        raise self.fail(stmt, "this assignment target")

    def statements(self, body: list[ast.stmt], indent: int) -> list[str]:
        out: list[str] = []
        pad = "    " * indent
        for stmt in body:
            for line in self.statement(stmt, indent):
                out.append(pad + line if line else line)
        return out

    def statement(self, stmt: ast.stmt, indent: int) -> list[str]:
        if isinstance(stmt, ast.Expr):
            if isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                return []  # a docstring
            if isinstance(stmt.value, ast.Call):
                code, _ = self.call(stmt.value)
                return [f"{code};"]
            raise self.fail(stmt, "an expression statement that is not a call")
        if isinstance(stmt, ast.Pass):
            return []
        if isinstance(stmt, ast.Assign):
            if len(stmt.targets) != 1:
                raise self.fail(stmt, "a chained assignment")
            target = stmt.targets[0]
            if isinstance(target, ast.Tuple):
                return self.tuple_assign(target, stmt.value, stmt)
            if isinstance(target, ast.Name) and target.id in self.aliases:
                return []  # a constant, folded where it is used
            code, kind = self.expr(stmt.value)
            line = self.assign_to(target, code, kind, stmt)
            return [line] if line else []
        if isinstance(stmt, ast.AugAssign):
            value = ast.BinOp(
                left=_load(stmt.target), op=stmt.op, right=stmt.value, lineno=stmt.lineno
            )
            code, kind = self.expr(value)
            return [self.assign_to(stmt.target, code, kind, stmt)]
        if isinstance(stmt, ast.If):
            lines = [f"if ({self.as_bool(*self.expr(stmt.test))}) {{"]
            lines += self.statements(stmt.body, 1)
            orelse = stmt.orelse
            while len(orelse) == 1 and isinstance(orelse[0], ast.If):
                branch = orelse[0]
                lines.append(f"}} else if ({self.as_bool(*self.expr(branch.test))}) {{")
                lines += self.statements(branch.body, 1)
                orelse = branch.orelse
            if orelse:
                lines.append("} else {")
                lines += self.statements(orelse, 1)
            lines.append("}")
            return lines
        if isinstance(stmt, ast.For):
            return self.for_loop(stmt)
        if isinstance(stmt, ast.Return):
            returns = self.signature_.returns
            if stmt.value is None:
                if returns is not None:
                    raise self.fail(stmt, "a bare return in a function with a result")
                return ["return;"]
            if isinstance(returns, tuple):
                if not isinstance(stmt.value, ast.Tuple) or len(stmt.value.elts) != len(returns):
                    raise self.fail(stmt, "returning something else than the annotated tuple")
                lines = []
                for index, (element, kind) in enumerate(zip(stmt.value.elts, returns, strict=True)):
                    code, vkind = self.expr(element)
                    lines.append(f"*hm_out_{index} = {self.cast(code, vkind, kind)};")
                return [*lines, "return;"]
            if returns is None:
                raise self.fail(stmt, "returning a value from a function annotated None")
            code, kind = self.expr(stmt.value)
            return [f"return {self.cast(code, kind, returns)};"]
        raise self.fail(stmt, f"the statement {type(stmt).__name__}")

    def tuple_assign(self, target: ast.Tuple, value: ast.expr, stmt: ast.stmt) -> list[str]:
        if isinstance(value, ast.Call):
            callee = self.callee(value)
            if not isinstance(callee, Translated):
                raise self.fail(stmt, "unpacking a call of this function")
            returns = self.call_returns(value)
            if len(returns) != len(target.elts):
                raise self.fail(stmt, "unpacking into the wrong number of names")
            temps = []
            for kind in returns:
                self.temp += 1
                temps.append((f"hm_tuple_{self.temp}", kind))
            code, _ = self.user_call(value, callee, [f"&{name}" for name, _ in temps])
            lines = ["{"]
            lines += [f"    {kind} {name};" for name, kind in temps]
            lines.append(f"    {code};")
            for element, (name, kind) in zip(target.elts, temps, strict=True):
                line = self.assign_to(element, name, kind, stmt)
                if line:
                    lines.append("    " + line)
            return [*lines, "}"]
        if not isinstance(value, ast.Tuple) or len(value.elts) != len(target.elts):
            raise self.fail(stmt, "this tuple assignment")
        values = []
        for element, source in zip(target.elts, value.elts, strict=True):
            if isinstance(element, ast.Name) and element.id in self.aliases:
                continue
            code, kind = self.expr(source)
            self.temp += 1
            values.append((element, f"hm_tuple_{self.temp}", code, kind))
        if not values:
            return []
        lines = ["{"]
        lines += [f"    const {kind} {name} = {code};" for _, name, code, kind in values]
        for element, name, _, kind in values:
            lines.append("    " + self.assign_to(element, name, kind, stmt))
        return [*lines, "}"]

    def for_loop(self, stmt: ast.For) -> list[str]:
        call = stmt.iter
        if not (isinstance(call, ast.Call) and self.callee(call) is range) or call.keywords:
            raise self.fail(stmt, "a for loop over anything but range()")
        assert isinstance(stmt.target, ast.Name)
        index = self.var(stmt.target.id)
        args = call.args
        start: ast.expr = ast.Constant(0)
        if len(args) == 1:
            stop = args[0]
        elif len(args) == 2:
            start, stop = args
        else:
            raise self.fail(stmt, "range() with a step")
        start_code, start_kind = self.expr(start)
        if start_kind == DOUBLE:
            raise self.fail(stmt, "a float range start")
        lines = []
        if isinstance(stop, ast.Call) and self.callee(stop) is compiled.bounded:
            if len(stop.args) != 2 or stop.keywords:
                raise self.fail(stmt, "bounded() without (count, limit)")
            try:
                limit = self.constant(stop.args[1])
            except _NotConstant:
                raise self.fail(stmt, "bounded() with a limit that is not a constant") from None
            count_code, count_kind = self.expr(stop.args[0])
            self.temp += 1
            count = f"hm_count_{self.temp}"
            lines.append("{")
            lines.append(f"    const int64_t {count} = {self.cast(count_code, count_kind, INT)};")
            lines.append(
                f"    for ({index} = {self.cast(start_code, start_kind, INT)}; "
                f"{index} < {c_int(int(limit))}; ++{index}) {{"
            )
            lines.append(f"        if ({index} >= {count}) {{")
            lines.append("            break;")
            lines.append("        }")
            lines += self.statements(stmt.body, 2)
            lines.append("    }")
            lines.append("}")
            return lines
        try:
            limit = self.constant(stop)
        except _NotConstant:
            raise self.fail(
                stmt,
                "a loop bound that is not fixed (write range(bounded(count, LIMIT)), "
                "headmotion.compiled.bounded)",
            ) from None
        lines.append(
            f"for ({index} = {self.cast(start_code, start_kind, INT)}; "
            f"{index} < {c_int(int(limit))}; ++{index}) {{"
        )
        lines += self.statements(stmt.body, 1)
        lines.append("}")
        return lines

    # -- the function ---------------------------------------------------------------------
    def run(self) -> Translated:
        signature = self.signature()
        self.signature_ = signature
        self.param_types = {name: kind for name, kind, _ in signature.params}
        self.written: set[str] = set()
        body = self.node.body
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]
        self.inferring = True
        self.infer_locals(body)
        self.inferring = False
        lines = self.statements(body, 1)
        signature.written = {name for name in self.written if self.param_types.get(name) == ARRAY}
        params = []
        for name, kind, _ in signature.params:
            if kind == ARRAY:
                const = "" if name in signature.written else "const "
                params.append(f"{const}double *{self.var(name)}")
            else:
                params.append(f"{kind} {self.var(name)}")
        returns = signature.returns
        if isinstance(returns, tuple):
            params += [f"{kind} *hm_out_{i}" for i, kind in enumerate(returns)]
            result = "void"
        else:
            result = "void" if returns is None else returns
        head = f"static {'inline ' if signature.inline else ''}{result} {signature.name}("
        head += ", ".join(params) + ")"
        declarations = []
        for name, kind in self.locals.items():
            zero = {DOUBLE: "0.0", INT: "0", BOOL: "false"}[kind]
            declarations.append(f"    {kind} {self.var(name)} = {zero};")
        unused = [
            f"    (void){self.var(name)};"
            for name in [*self.param_types, *self.locals]
            if name not in self.reads
        ]
        source = f"{self.path}:{self.first_line}"
        text = "\n".join(
            [
                f"/* {self.func.__module__}.{self.func.__qualname__} ({_relative(source)}) */",
                head,
                "{",
                *declarations,
                *unused,
                *lines,
                "}",
            ]
        )
        return Translated(signature, text, self.func, self.first_line, self.path)


class _Unknown(Exception):
    """A local's type is not known yet (type inference goes round again)."""


class _Default:
    def __init__(self, value: Any) -> None:
        self.value = value


def _load(target: ast.expr) -> ast.expr:
    if isinstance(target, ast.Name):
        return ast.Name(id=target.id, ctx=ast.Load(), lineno=getattr(target, "lineno", 1))
    if isinstance(target, ast.Subscript):
        return ast.Subscript(
            value=target.value,
            slice=target.slice,
            ctx=ast.Load(),
            lineno=getattr(target, "lineno", 1),
        )
    return target


def _relative(path: str) -> str:
    marker = "/src/headmotion/"
    return "headmotion/" + path.split(marker, 1)[1] if marker in path else path


HELPERS = """\
/* min and max as numba lowers them: the accumulator is replaced when the new value compares
   strictly better, so a NaN second argument loses (as in Python) */
static inline double hm_max_f(double acc, double value) { return value > acc ? value : acc; }
static inline double hm_min_f(double acc, double value) { return value < acc ? value : acc; }
static inline int64_t hm_max_i(int64_t acc, int64_t value) { return value > acc ? value : acc; }
static inline int64_t hm_min_i(int64_t acc, int64_t value) { return value < acc ? value : acc; }
"""
