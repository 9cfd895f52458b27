"""The ``headmotion`` command line: ``python -m headmotion`` or the ``headmotion`` script."""

from headmotion.cli import design as _design  # noqa: F401  (registers its commands)
from headmotion.cli import identify as _identify  # noqa: F401  (registers its commands)
from headmotion.cli import paper as _paper  # noqa: F401  (registers its commands)
from headmotion.cli.app import app, main

__all__ = ["app", "main"]
