"""The package's in-memory caches: all found, all bounded, and clearing them changes no result."""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import numpy as np

import golfswing_ocp
from golfswing_ocp.caches import cache_report, clear_caches
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import simulate

PACKAGE = Path(golfswing_ocp.__file__).parent


def _decorated_in_source() -> int:
    """An independent count: every function the source decorates with lru_cache / cache."""
    count = 0
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                for dec in node.decorator_list:
                    target = dec.func if isinstance(dec, ast.Call) else dec
                    name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
                    count += name in ("lru_cache", "cache")
    return count


def test_every_cache_is_found_and_bounded() -> None:
    for m in pkgutil.walk_packages(golfswing_ocp.__path__, "golfswing_ocp."):
        if not m.name.endswith("__main__"):
            importlib.import_module(m.name)
    report = cache_report()
    assert len(report) == _decorated_in_source()
    unbounded = [f"{c.module}.{c.name}" for c in report if c.maxsize is None]
    assert not unbounded, f"unbounded caches grow without limit in a long session: {unbounded}"


def test_clearing_changes_no_result() -> None:
    h1 = load_subject("H1")
    before = simulate(h1)
    assert clear_caches() == len(cache_report())
    assert all(c.size == 0 for c in cache_report())
    after = simulate(h1)
    np.testing.assert_allclose(after.x, before.x, rtol=0, atol=1e-12)
    assert after.head_speed == before.head_speed
