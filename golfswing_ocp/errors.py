"""The one exception family for bad user input (problem files, logs, command-line values).

The CLI turns any :class:`InputError` into a message on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Input that cannot be used as given. The message says where (file, line, key/column)."""
