"""Every public entry point (``golfswing_ocp.__all__``) has a numpydoc docstring (issue 23 section 1).

A callable with parameters documents each of them, by its name in the signature, in a
``Parameters`` section; a function has a ``Returns`` section; every name has an ``Examples``
section with at least one ``>>>`` line. The examples themselves run in tests/test_doctests.py.
The sections are read by the plain numpydoc layout (a title underlined with dashes), not by
numpydoc itself, which is only in the ``docs`` extra.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

import pytest

import golfswing_ocp
from golfswing_ocp.simulate import simulate

#: the most used entry point, which is not exported at the top level yet (golfswing_ocp/__init__.py)
EXTRA: dict[str, Callable] = {"golfswing_ocp.simulate.simulate": simulate}


def sections(doc: str) -> dict[str, list[str]]:
    """The numpydoc sections of a (dedented) docstring: title -> its lines, the underline left out."""
    lines = doc.splitlines()
    out: dict[str, list[str]] = {}
    current: list[str] | None = None
    i = 0
    while i < len(lines):
        title, under = lines[i], lines[i + 1].strip() if i + 1 < len(lines) else ""
        if title.strip() and not title[0].isspace() and under and set(under) == {"-"}:
            current = out.setdefault(title.strip(), [])
            i += 2
            continue
        if current is not None:
            current.append(lines[i])
        i += 1
    return out


def documented_parameters(lines: list[str]) -> set[str]:
    """The names a Parameters section documents: its unindented lines, ``a, b : type`` or ``a``."""
    names: set[str] = set()
    for line in lines:
        if line.strip() and not line[0].isspace():
            names |= {n.strip().lstrip("*") for n in line.split(" : ")[0].split(",")}
    return names


def signature_parameters(obj: Callable) -> set[str] | None:
    """The parameter names of ``obj`` (a class: of its constructor), None where Python cannot tell
    (a class whose constructor is a builtin's, as an exception's)."""
    try:
        sig = inspect.signature(obj)
    except ValueError:
        return None
    return {name for name in sig.parameters if name != "self"}


def problems(obj: Callable) -> list[str]:
    """What the docstring of ``obj`` lacks, as texts; empty when it is complete."""
    doc = inspect.getdoc(obj) or ""
    found = sections(doc)
    out = []
    params = signature_parameters(obj)
    if params is None and inspect.isclass(obj):  # an exception: it takes its message
        params = {"args"}
    if params:
        if "Parameters" not in found:
            out.append("no Parameters section")
        else:
            documented = documented_parameters(found["Parameters"])
            if params != documented:
                out.append(f"Parameters documents {sorted(documented)}, the signature has {sorted(params)}")
    if not inspect.isclass(obj) and "Returns" not in found:
        out.append("no Returns section")
    if ">>>" not in "\n".join(found.get("Examples", [])):
        out.append("no Examples section with an example")
    return out


ENTRY_POINTS = {name: getattr(golfswing_ocp, name) for name in golfswing_ocp.__all__}
ENTRY_POINTS |= EXTRA


@pytest.mark.parametrize("name", sorted(ENTRY_POINTS))
def test_entry_point_is_documented(name: str) -> None:
    assert problems(ENTRY_POINTS[name]) == [], name


def test_the_check_finds_what_is_missing() -> None:
    # the check itself must be able to fail: an undocumented function, a misnamed parameter
    def bare(x: float) -> float:
        return x

    def misnamed(x: float, y: float) -> float:
        """Add.

        Parameters
        ----------
        x, z : float
            The terms.

        Returns
        -------
        float

        Examples
        --------
        >>> 1 + 1
        2
        """
        return x + y

    assert problems(bare) == ["no Parameters section", "no Returns section",
                              "no Examples section with an example"]  # fmt: skip
    assert problems(misnamed) == ["Parameters documents ['x', 'z'], the signature has ['x', 'y']"]
