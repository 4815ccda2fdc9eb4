"""What golfswing_ocp keeps between calls, and how to let it go.

Two kinds of cache, both keyed on everything their value depends on:

- **In memory**, per process: ``functools.lru_cache`` on the functions that build CasADi graphs
  (one model graph per shaft layout, its lean step, mapped and compiled kernels, the OCP's
  pieces), on modal solves of a club, and on small derived tables. Each is bounded (its
  ``maxsize``); :func:`cache_report` lists them with their sizes, and :func:`clear_caches` empties
  them all, for a long session that has built many layouts, or a test that must start cold.
  Clearing never changes a result, only the time of the next call.
- **On disk**: the compiled C of kernels and generated projects, in ``$GOLFSWING_CACHE`` or
  ``~/.cache/golfswing_ocp`` (:func:`golfswing_ocp.cbuild.cache_dir`). Each entry is keyed on its
  C source, compiler, flags and the CPU's instruction set; delete the folder to rebuild all.

The in-memory caches are found by walking the package's loaded modules (every module-level
function and class attribute that carries ``cache_clear``), so a new ``lru_cache`` anywhere in the
package is covered without registering it here.

Examples
--------
>>> from golfswing_ocp import caches
>>> from golfswing_ocp.model import build_model
>>> model = build_model()
>>> any(c.name == "_build_model" and c.size >= 1 for c in caches.cache_report())
True
>>> caches.clear_caches() >= 1
True
>>> [c.size for c in caches.cache_report() if c.name == "_build_model"]
[0]
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["CacheInfo", "cache_report", "clear_caches"]


@dataclass(frozen=True)
class CacheInfo:
    """One in-memory cache: where it is, its bound and what it holds now."""

    module: str
    name: str
    maxsize: int | None  #: None would be unbounded (a test refuses that for the package)
    size: int
    hits: int
    misses: int


def _cached_functions() -> Iterator[tuple[str, str, Any]]:
    for module_name, module in sorted(sys.modules.items()):
        if module is None or not (module_name == "golfswing_ocp" or module_name.startswith("golfswing_ocp.")):
            continue
        for attr, value in sorted(vars(module).items()):
            if getattr(value, "__module__", None) != module_name:
                continue  # imported from elsewhere: reported by its own module
            if hasattr(value, "cache_clear") and hasattr(value, "cache_info"):
                yield module_name, attr, value
            elif isinstance(value, type):
                for member, inner in sorted(vars(value).items()):
                    inner = getattr(inner, "fget", inner)  # a cached property's getter
                    if hasattr(inner, "cache_clear") and hasattr(inner, "cache_info"):
                        yield module_name, f"{attr}.{member}", inner


def cache_report() -> list[CacheInfo]:
    """Every in-memory cache of the loaded golfswing_ocp modules, with its bound and size."""
    out = []
    for module, name, fn in _cached_functions():
        info = fn.cache_info()
        out.append(CacheInfo(module, name, info.maxsize, info.currsize, info.hits, info.misses))
    return out


def clear_caches() -> int:
    """Empty every in-memory cache of the package; return how many caches there were.

    The next call of a cached function rebuilds its value (a graph, a modal solve), so it is
    slower once; no result changes. The on-disk build cache is left alone (see the module doc).

    Returns
    -------
    int
        The number of in-memory caches emptied (those of the modules loaded so far).

    Examples
    --------
    >>> from golfswing_ocp import build_model, clear_caches
    >>> from golfswing_ocp.caches import cache_report
    >>> model = build_model()
    >>> clear_caches() == len(cache_report())
    True
    >>> build_model() is model   # built again: an equal graph, not the cached object
    False
    """
    count = 0
    for _, _, fn in _cached_functions():
        fn.cache_clear()
        count += 1
    return count
