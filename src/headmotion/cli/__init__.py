"""The ``headmotion`` command line: ``python -m headmotion`` or the ``headmotion`` script."""

from headmotion.cli.app import app, main, working

# Each module registers its commands on the shared app; `--help` lists them in this order.
# They load the numerical libraries (python-control, scipy: seconds on a 2-core machine), so a
# spinner shows from the start.
with working("loading headmotion…"):
    # isort: off
    from headmotion.cli import paper as _paper  # noqa: F401
    from headmotion.cli import design as _design  # noqa: F401
    from headmotion.cli import identify as _identify  # noqa: F401
    from headmotion.cli import procedure as _procedure  # noqa: F401
    from headmotion.cli import compare as _compare  # noqa: F401
    from headmotion.cli import runtime as _runtime  # noqa: F401
    from headmotion.cli import dashboard as _dashboard  # noqa: F401
    from headmotion.cli import sweep as _sweep  # noqa: F401
    from headmotion.cli import export as _export  # noqa: F401
    # isort: on

__all__ = ["app", "main"]
