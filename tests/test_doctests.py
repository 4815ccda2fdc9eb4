"""Every ``Examples`` section in the package runs, as a doctest, and prints what it says."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import golfswing_ocp


def _modules_with_examples() -> list[str]:
    names = [m.name for m in pkgutil.walk_packages(golfswing_ocp.__path__, "golfswing_ocp.")
             if not m.name.endswith("__main__")]  # nothing to test in the entry module
    finder = doctest.DocTestFinder()
    return [n for n in ["golfswing_ocp", *names]
            if any(t.examples for t in finder.find(importlib.import_module(n)))]  # fmt: skip


MODULES = _modules_with_examples()


def test_the_examples_are_found() -> None:
    # a guard on the finder itself: these modules are known to hold examples
    assert {"golfswing_ocp.model", "golfswing_ocp.shipped"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed"


def test_the_top_level_names_resolve_to_their_homes() -> None:
    for name in golfswing_ocp.__all__:
        value = getattr(golfswing_ocp, name)
        home = importlib.import_module(f"golfswing_ocp.{golfswing_ocp._HOMES[name]}")
        assert value is getattr(home, name), name

