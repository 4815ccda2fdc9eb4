"""golfswing_ocp: the flexible-club golf swing of Chen, Inoue & Shibata (2008), as one CasADi graph.

The user's entry points are importable from here; each lives in the module of its job, which is
imported only when the name is first used (so ``import golfswing_ocp`` stays light, and the
command line's ``--help`` answers at once).

Examples
--------
>>> import golfswing_ocp as gs
>>> from golfswing_ocp.simulate import simulate
>>> swing = simulate(gs.load_subject("H1"))
>>> round(swing.head_speed, 2)   # the paper's golfer H1 with its trapezoid torque
16.19

``simulate`` itself is not exported here yet: the name is its module's, ``golfswing_ocp.simulate``,
and a package attribute that shadowed the module would make ``import golfswing_ocp.simulate as
sim`` give the function. It moves here when the simulator's module is split into rooms.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the module that owns it
_HOMES = {
    "load_subject": "params",
    "load_club": "params",
    "build_model": "model",
    "model_for": "model",
    "parameter_vector": "model",
    "set_parameters": "model",
    "club_modes": "model",
    "Layout": "model",
    "load_sweep": "sweep",
    "run_sweep": "sweep",
    "simulate_batch": "sweep",
    "load_problem": "ocp",
    "solve": "ocp",
    "identify_swing": "identify",
    "load_identify_settings": "identify",
    "identify_ringdown": "ringdown",
    "emulate": "impedance",
    "generate": "codegen",
    "read_log": "logs",
    "find_log": "shipped",
    "shipped_files": "shipped",
    "clear_caches": "caches",
    "InputError": "errors",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'golfswing_ocp' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOMES])

