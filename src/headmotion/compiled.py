"""How headmotion compiles its per-sample loops: :func:`compiled_loop`.

Every loop that runs blocks sample by sample (the simulation kernel, the procedure kernel, the
runtime's controller sample) is compiled with numba's *parallel* pipeline with every parallel
transformation switched off. It adds no threads and changes no arithmetic: results are
bit-identical to the plain ``@njit`` build. What it adds is the pipeline's IR clean-up.

Why it matters (measured in issue 7): numba inlines an ``inline="always"`` block by binding
each of its array arguments to a new variable (``cascade_step_p = control_p``), and it lowers
each such binding to an NRT reference-count increment when the variable is assigned and a
decrement when it dies. LLVM's reference-count pruning removes the pairs that sit in one basic
block, but the blocks' branches (stick-slip, contact switching, the limits) leave pairs that
cross blocks inside the control loop: 25 such bindings in the simulation kernel, each an
atomic read-modify-write in the per-sample path. ``perf`` put 18 % of all samples of a single-
scenario run (Python start-up included) on the two atomic instructions of numba's JIT-compiled
NRT helpers. The
parallel pipeline's ``ParforPass`` runs copy propagation and dead-variable removal over the
whole function before lowering, which deletes those bindings (0 remain). One scenario then runs
3.5x faster when called directly, bit for bit the same. (Inside ``run_batch``, before this
change, a scenario ran 1.7x faster than when called directly; the batch's gufunc is built by
the parallel pipeline with ``noalias`` arguments and LLVM inlines the scenario into it. That
path was not dissected further: both now run at the same per-thread speed.)

Alternatives considered: hoisting every parameter into locals (a rewrite of every block and
a second copy of their layouts), ``_nrt=False`` (a private numba option that forbids the
scratch arrays), and a custom numba pass pipeline (internal API). Aliasing, the first
suspect, was ruled out: compiling with numba's ``noalias`` flag forced on changed nothing.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit
from numba.core.errors import NumbaPerformanceWarning

F = TypeVar("F", bound=Callable[..., Any])

IR_CLEANUP_ONLY = {
    "comprehension": False,
    "reduction": False,
    "inplace_binop": False,
    "setitem": False,
    "numpy": False,
    "stencil": False,
    "fusion": False,
    "prange": False,
}
"""numba's ``parallel`` options with every transformation off: only the IR clean-up runs."""

# With no transformation to make, numba warns that parallel=True did nothing; here that is
# the point, so exactly that warning is silenced, and only for it.
warnings.filterwarnings(
    "ignore",
    message=r"(?s).*keyword argument 'parallel=True' was specified but no transformation",
    category=NumbaPerformanceWarning,
)


def compiled_loop(func: F) -> F:
    """Compile a per-sample loop (cached, numpy error model, the clean-up pipeline)."""
    # numba's stubs type `parallel` as a bool; the options dict is its documented other form
    options: dict[str, Any] = {"parallel": IR_CLEANUP_ONLY}
    compiled: F = njit(cache=True, error_model="numpy", **options)(func)
    return compiled
