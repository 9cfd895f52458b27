"""Packed layouts: offsets from declared sizes, every layout of the package, the bundles'
stacking, and the IR the clean-up pass leaves."""

from __future__ import annotations

import ast
import importlib
import inspect
import io
import re
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from numba import njit
from numba.core.registry import CPUDispatcher

import headmotion
from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.layout import DECLARED, packed, span, stack_batch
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
    fresh = arrays._replace(control_s=arrays.control_s.copy(), plant_s=arrays.plant_s.copy())
    dispatcher(fresh, 10, 0, np.zeros(kernel.N_METRICS), np.zeros((0, kernel.N_RECORD)), 1)
    text = io.StringIO()
    dispatcher.inspect_types(file=text)
    return len(re.findall(r"^\s*#\s+\S+ = \S+\s+:: array", text.getvalue(), re.MULTILINE))


def test_the_clean_up_pass_leaves_no_array_copies_in_the_kernel() -> None:
    """The speed fix of issue 7, checked on the typed IR rather than by timing: numba's
    inlining binds each block's array arguments to new variables, each an NRT reference count
    in the loop; the clean-up pass (headmotion.compiled) must remove every one of them. The
    first line shows the count sees them: plain numba leaves some (8 since the one plant step
    of issue 15 inlines fewer blocks with array arguments; there were more than 10 before)."""
    assert array_copies(njit(error_model="numpy")(kernel.run_scenario.py_func)) > 0
    assert array_copies(kernel.run_scenario) == 0


# -- every layout of the package ------------------------------------------------------------

PACKAGE = Path(headmotion.__file__).parent
COMPILED = ("njit", "compiled_loop")


def package_modules() -> dict[str, ast.Module]:
    """Every module of headmotion, by dotted name, parsed (and imported: its layouts declared)."""
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name.endswith("__main__"):
            continue
        importlib.import_module(name)
        modules[name] = ast.parse(path.read_text())
    return modules


def imports(module: str, tree: ast.Module) -> dict[str, tuple[str, str | None]]:
    """Local name -> (module, attribute or None for the module itself)."""
    names: dict[str, tuple[str, str | None]] = {}
    is_package = hasattr(sys.modules[module], "__path__")
    package = module if is_package else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            base = node.module if node.level == 0 else f"{package}.{node.module}"
            for alias in node.names:
                target = f"{base}.{alias.name}"
                local = alias.asname or alias.name
                if target in sys.modules:
                    names[local] = (target, None)
                else:
                    names[local] = (base, alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    names[alias.asname] = (alias.name, None)
    return names


def offsets_names(tree: ast.Module) -> dict[str, str]:
    """``NAME, N_NAME = packed(Layout)`` at module level: NAME -> Layout."""
    found = {}
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and isinstance(node.value, ast.Call)
            and isinstance(node.value.func, ast.Name)
            and node.value.func.id == "packed"
            and isinstance(node.targets[0], ast.Tuple)
        ):
            found[node.targets[0].elts[0].id] = node.value.args[0].id  # type: ignore[attr-defined]
    return found


def is_compiled(node: ast.FunctionDef) -> bool:
    return any(any(c in ast.unparse(d) for c in COMPILED) for d in node.decorator_list)


class Resolver:
    """Which layout's offsets an expression of one module names."""

    def __init__(self, module: str, tree: ast.Module) -> None:
        self.module = module
        self.imported = imports(module, tree)
        self.local = offsets_names(tree)

    def owner(self, node: ast.expr, aliases: dict[str, tuple[str, str]]) -> tuple[str, str] | None:
        """``(module, offsets name)`` of ``PARAMS``, ``stage.STATE``, an alias of one, or None."""
        if isinstance(node, ast.Name):
            if node.id in aliases:
                return aliases[node.id]
            if node.id in self.local:
                return (self.module, node.id)
            found = self.imported.get(node.id)
            if found is not None and found[1] is not None:
                return (found[0], found[1])
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            found = self.imported.get(node.value.id)
            if found is not None and found[1] is None:
                return (found[0], node.attr)
        return None

    def uses(self, body: ast.AST, into: set[tuple[str, str, str]]) -> None:
        """Add the fields ``body`` reads through offsets (local aliases ``P = PARAMS`` too)."""
        aliases: dict[str, tuple[str, str]] = {}
        for node in ast.walk(body):
            if isinstance(node, ast.Assign):
                targets, values = node.targets[0], node.value
                pairs = (
                    list(zip(targets.elts, values.elts, strict=False))
                    if isinstance(targets, ast.Tuple) and isinstance(values, ast.Tuple)
                    else [(targets, values)]
                )
                for target, value in pairs:
                    owner = self.owner(value, aliases)
                    if isinstance(target, ast.Name) and owner is not None:
                        aliases[target.id] = owner
        for node in ast.walk(body):
            if isinstance(node, ast.Attribute):
                owner = self.owner(node.value, aliases)
                if owner is not None:
                    into.add((*owner, node.attr))


def field_uses(modules: dict[str, ast.Module]) -> tuple[set, set]:
    """Fields ``(module, offsets name, field)`` referenced in compiled functions, and anywhere."""
    in_compiled: set[tuple[str, str, str]] = set()
    anywhere: set[tuple[str, str, str]] = set()
    for module, tree in modules.items():
        resolver = Resolver(module, tree)
        constants = {
            node.targets[0].id: node.value
            for node in tree.body
            if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)
        }
        compiled = [n for n in tree.body if isinstance(n, ast.FunctionDef) and is_compiled(n)]
        for function in compiled:
            resolver.uses(function, in_compiled)
            for name in {n.id for n in ast.walk(function) if isinstance(n, ast.Name)}:
                if name in constants:  # a module constant the function reads (POSITION = ...)
                    resolver.uses(constants[name], in_compiled)
        resolver.uses(tree, anywhere)
    return in_compiled, anywhere


def declared_layouts(modules: dict[str, ast.Module]) -> list[tuple[str, str, type]]:
    """(module, offsets name, layout class) of every layout of the package."""
    found = []
    for module, tree in modules.items():
        for name, layout in offsets_names(tree).items():
            found.append((module, name, getattr(sys.modules[module], layout)))
    return found


def test_no_layout_has_overlapping_fields() -> None:
    modules = package_modules()
    layouts = declared_layouts(modules)
    assert len(layouts) >= 30
    assert {layout for _, _, layout in layouts} <= set(DECLARED)
    for _module, _name, layout in layouts:
        offsets, size = DECLARED[layout]
        sizes = layout._field_defaults
        at = 0
        for field in layout._fields:
            assert getattr(offsets, field) == at, (layout.__name__, field)
            at += sizes[field]
        assert at == size, layout.__name__


def test_every_field_is_read_by_its_block() -> None:
    """A field of a layout the compiled code reads is read (or, for an output, written) by
    compiled code; a Python-only layout (a log row) has every field used somewhere."""
    modules = package_modules()
    in_compiled, anywhere = field_uses(modules)
    unused = []
    for module, name, layout in declared_layouts(modules):
        fields = {(module, name, field) for field in layout._fields}
        used = in_compiled if fields & in_compiled else anywhere
        unused += [f"{module}.{layout.__name__}.{field}" for _, _, field in sorted(fields - used)]
    assert not unused, unused


def test_no_compiled_function_takes_more_than_eight_parameters() -> None:
    package_modules()
    counts = {}
    for module in [m for m in sys.modules if m.startswith("headmotion.")]:
        for name, value in vars(sys.modules[module]).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == module:
                counts[f"{module}.{name}"] = len(inspect.signature(value.py_func).parameters)
    assert len(counts) > 50
    assert {name: n for name, n in counts.items() if n > 8} == {}


class Run(NamedTuple):
    samples: np.ndarray
    state: np.ndarray
    seed: int


def test_stack_batch_pads_stacks_and_keeps_the_bundle() -> None:
    batch = stack_batch(
        [Run(np.arange(2.0), np.ones((2, 3)), 7), Run(np.arange(3.0), np.zeros((2, 3)), 8)]
    )
    assert isinstance(batch, Run)
    np.testing.assert_array_equal(batch.samples, [[0.0, 1.0, 0.0], [0.0, 1.0, 2.0]])
    assert batch.state.shape == (2, 2, 3) and batch.state.flags.c_contiguous
    assert batch.seed.dtype == np.int64 and batch.seed.tolist() == [7, 8]
    with pytest.raises(ValueError, match="at least one"):
        stack_batch([])


BUNDLES = {"ScenarioArrays", "ProcedureArrays", "ProcedureOutputs", "PlantArrays"}


def test_bundles_are_unpacked_at_entry_never_handed_to_inlined_blocks() -> None:
    """A kernel unpacks its bundle once at its entry; an inlined block gets arrays. Handed
    into inlined blocks, a bundle made the clean-up pass (headmotion.compiled) compute other
    numbers than plain numba does (measured in issue 15), so no compiled function may do it."""
    modules = package_modules()
    inlined = {
        node.name
        for tree in modules.values()
        for node in tree.body
        if isinstance(node, ast.FunctionDef)
        and any("inline=" in ast.unparse(d) for d in node.decorator_list)
    }
    handed = []
    for module, tree in modules.items():
        for function in [n for n in tree.body if isinstance(n, ast.FunctionDef)]:
            if not is_compiled(function):
                continue
            bundles = {
                a.arg
                for a in function.args.args
                if a.annotation is not None and ast.unparse(a.annotation) in BUNDLES
            }
            for node in ast.walk(function):
                if (
                    isinstance(node, ast.Assign)
                    and isinstance(node.value, ast.Call)
                    and ast.unparse(node.value.func) in BUNDLES
                ):
                    bundles |= {t.id for t in node.targets if isinstance(t, ast.Name)}
            for node in ast.walk(function):
                if isinstance(node, ast.Call) and ast.unparse(node.func).split(".")[-1] in inlined:
                    names = [a.id for a in node.args if isinstance(a, ast.Name)]
                    handed += [f"{module}.{function.name}: {n}" for n in names if n in bundles]
    assert len(inlined) > 50
    assert not handed, handed
