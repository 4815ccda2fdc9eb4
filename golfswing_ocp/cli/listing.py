"""``golfswing list [CATEGORY]``: what ships with the package, usable by name from any folder.

(The module is not called ``list``: as an attribute of the cli package it would shadow the builtin
there.)
"""

from __future__ import annotations

import argparse

from ._common import emit_json

# the categories' names only (the library's shipped module is imported inside run, to keep
# --help light); a test holds them equal to golfswing_ocp.shipped.CATEGORIES
_CHOICES = ("subjects", "clubs", "problems", "sweeps", "settings", "logs")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="the shipped subjects, clubs, problems, sweeps, settings and logs",
        description="List the files that ship with golfswing_ocp. Every command accepts them by "
        "name from any folder (golfswing optimize R_max_head_speed, golfswing identify swing_R_noisy).",
    )
    p.add_argument("category", nargs="?", choices=_CHOICES, help="one category (default: all)")
    p.add_argument("--json", action="store_true", help="print {category: {name: {path, about}}} as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..shipped import CATEGORIES, describe, shipped_files

    categories = [args.category] if args.category else list(CATEGORIES)
    table = {c: shipped_files(c) for c in categories}
    if args.json:
        emit_json({c: {name: {"path": str(path), "about": describe(path)} for name, path in files.items()}
                   for c, files in table.items()})  # fmt: skip
        return 0
    for c in categories:
        print(f"{c}: {CATEGORIES[c]}")
        width = max((len(n) for n in table[c]), default=0)
        for name, path in table[c].items():
            print(f"  {name:<{width}}  {describe(path)}")
    return 0
