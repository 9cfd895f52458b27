"""User-facing errors.

A :class:`UserError` is bad input from the person running the tool (a config value, a CSV line,
a CLI argument). The CLI prints its message as one line and exits with code 2; it never shows a
traceback for one.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user, reported as one line and exit code 2.

    Parameters
    ----------
    message
        One line that names the field or line, the value, and what is allowed.
    """

    exit_code = 2

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))
