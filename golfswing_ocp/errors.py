"""The one exception family for bad user input (problem files, logs, command-line values).

The CLI turns any :class:`InputError` into a message on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Input that cannot be used as given. The message says where (file, line, key/column).

    A :class:`ValueError`; its subclasses (a problem file's, a log's, a step the integrator
    cannot take ...) say more, and the command line turns any of them into its message on stderr
    and exit code 2.

    Parameters
    ----------
    *args : object
        As for :class:`ValueError`: the message first.

    Examples
    --------
    >>> from golfswing_ocp import InputError, load_subject
    >>> try:
    ...     load_subject("H9")
    ... except InputError as exc:
    ...     print(str(exc).split(";")[0])   # then the shipped subjects' names
    H9: no such problem file
    """
