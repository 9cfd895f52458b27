"""How headmotion compiles its per-sample loops: :func:`compiled_loop`.

Every function that runs blocks sample by sample and is compiled on its own (the simulation
kernel, the procedure kernel, the procedure's state machine) goes through numba's nopython
pipeline plus one pass: copy propagation and dead-variable removal over the whole function
(``numba.core.ir_utils.simplify``), right after typing. It changes no arithmetic: results are
bit-identical to the plain ``@njit`` build.

Why it matters (measured in issue 7): numba inlines an ``inline="always"`` block by binding
each of its array arguments to a new variable (``cascade_step_p = control_p``), and it lowers
each such binding to an NRT reference-count increment when the variable is assigned and a
decrement when it dies. LLVM's reference-count pruning removes the pairs that sit in one basic
block, but the blocks' branches (stick-slip, contact switching, the limits) leave pairs that
cross blocks inside the control loop: 25 such bindings in the simulation kernel, each an
atomic read-modify-write in the per-sample path. ``perf`` put 18 % of all samples of a single-
scenario run (Python start-up included) on the two atomic instructions of numba's JIT-compiled
NRT helpers. Copy propagation deletes those bindings (0 remain), and one scenario then runs
3.4x faster, bit for bit the same.

numba's parallel pipeline runs the same clean-up (in ``ParforPass``), which is why one
scenario inside ``run_batch`` (a ``prange`` body) already ran 1.7x faster than the same
scenario called directly; compiling with ``parallel=`` and every transformation off does it
too, but pays for the parfor passes: the procedure kernel then took 34 s to compile instead of
21 s. Aliasing, the first suspect, was ruled out: compiling with numba's ``noalias`` flag
forced on changed nothing. Hoisting every parameter into locals would have meant rewriting
every block, and ``_nrt=False`` forbids the kernels' scratch arrays.

What the pass is safe for (issue 15): a kernel takes a bundle (a NamedTuple of arrays), takes
its arrays out once at its entry, and hands arrays, never the bundle, to the inlined blocks.
Handed into inlined blocks instead, a bundle made the simulation kernel compute other numbers
with this pass than with plain ``@njit`` (measured on the paper preset: the plant's state and
the cascade's, each bundled alone, both diverged within 5 s), while the unpacked kernel is bit
for bit the plain one. ``tests/test_layout.py`` keeps bundles out of inlined blocks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit
from numba.core import ir_utils
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import FunctionPass, register_pass
from numba.core.typed_passes import NopythonRewrites

F = TypeVar("F", bound=Callable[..., Any])


@register_pass(mutates_CFG=True, analysis_only=False)
class CopyPropagation(FunctionPass):
    """Copy propagation and dead-variable removal over the whole typed function."""

    _name = "headmotion_copy_propagation"

    def __init__(self) -> None:
        FunctionPass.__init__(self)

    def run_pass(self, state: Any) -> bool:
        """Run numba's own ``simplify`` (the clean-up its parfor passes use)."""
        ir_utils.simplify(state.func_ir, state.typemap, state.calltypes, state.metadata)
        return True


class CleanupCompiler(CompilerBase):
    """numba's nopython pipeline with :class:`CopyPropagation` after the typed rewrites."""

    def define_pipelines(self) -> list[Any]:
        """The one pipeline."""
        pipeline = DefaultPassBuilder.define_nopython_pipeline(self.state)
        pipeline.add_pass_after(CopyPropagation, NopythonRewrites)
        pipeline.finalize()
        return [pipeline]


def compiled_loop(func: F) -> F:
    """Compile a per-sample loop or block on its own (cached, numpy error model, clean-up)."""
    compiled = njit(cache=True, error_model="numpy", pipeline_class=CleanupCompiler)(func)
    return cast(F, compiled)


@njit(cache=True, inline="always", error_model="numpy")
def bounded(count: int, limit: int) -> int:
    """A loop's trip count with its fixed upper bound: ``range(bounded(n, LIMIT))``.

    numba runs ``min(count, limit)`` iterations; the C generator (:mod:`headmotion.codegen`)
    emits a loop of ``limit`` iterations that stops after ``count``, so the exported C has a
    fixed loop bound while both run the same iterations. ``limit`` must be a module constant.

    Parameters
    ----------
    count
        The iterations wanted.
    limit
        The most the loop may ever run (a layout's size, such as ``lti.MAX_ORDER``).

    Returns
    -------
    int
        ``min(count, limit)``.
    """
    return min(count, limit)
