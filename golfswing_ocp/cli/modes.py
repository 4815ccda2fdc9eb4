"""``golfswing modes CLUB_OR_SUBJECT``: the shaft's assumed modes, frequencies and tip values."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..params import MAX_MODES as _MAX_MODES  # params is light: no numerical library
from ._common import add_plot, emit_json, plot_file, wrote

if TYPE_CHECKING:
    from ..params import Club


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "modes",
        help="natural frequencies, modal masses and mode shapes of a club's shaft",
        description="Solve the assumed modes of a club's shaft (clamped at the grip, with the head's "
        "mass and rotary inertia at the tip; a tapered [shaft.profile] by finite elements) and print "
        "the natural frequencies, the modal masses and the tip values phi(L), phi'(L).",
    )
    p.add_argument("club", metavar="CLUB_OR_SUBJECT",
                   help="a club file (club_robot or a path) or a subject (R, H1, ... or a path)")  # fmt: skip
    p.add_argument("--modes", type=int, metavar="N",
                   help=f"how many modes (1-{_MAX_MODES}; default: the file's [shaft] modes)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the modes as JSON")
    add_plot(p, "the mode shapes (and the EI and mass profiles)")
    p.set_defaults(func=run)


def mode_table(club: Club) -> dict[str, Any]:
    """The shaft's modes of ``club`` as JSON-ready numbers (see the command's description)."""
    import numpy as np

    from ..model import club_modes

    m = club_modes(club)
    mass = m.modal_mass
    return {
        "club": club.name,
        "source": str(club.source) if club.source else None,
        "shaft": "uniform" if club.profile is None else "tapered",
        "length_m": club.a3,
        "EI_n_m2": club.EI,
        "mass_per_length_kg_m": club.rho,
        "head_mass_kg": club.mR,
        "head_inertia_kg_m2": club.JR,
        "n_modes": m.n,
        "z": [float(v) for v in m.z],
        "omega_rad_s": [float(v) for v in m.omega],
        "frequencies_hz": [float(v / (2 * math.pi)) for v in m.omega],
        "modal_mass_kg": [float(v) for v in np.diag(mass)],
        "modal_mass_max_offdiagonal_kg": float(np.abs(mass - np.diag(np.diag(mass))).max()),
        "phi_tip": [float(v) for v in m.tip],
        "phi_tip_slope_1_m": [float(v) for v in m.tip_slope],
        # air drag ([shaft.aero]): a club without it has none, and says so
        "aero": club.aero is not None,
    }


SLOPE_HEAD = "phi'(L) 1/m"


def _text(t: dict[str, Any]) -> str:
    kind = "tapered (profile)" if t["shaft"] == "tapered" else "uniform"
    means = " (means)" if t["shaft"] == "tapered" else ""
    lines = [
        f"club {t['club']}: {kind} shaft, L = {t['length_m']:g} m, EI = {t['EI_n_m2']:.4g} N m^2, "
        f"rho = {t['mass_per_length_kg_m']:.4g} kg/m{means}; head {t['head_mass_kg']:g} kg, "
        f"{t['head_inertia_kg_m2']:.3g} kg m^2",
        "clamped at the grip; shapes normalised to int rho phi^2 dx = rho L, phi(L) > 0",
        "air drag: " + ("yes ([shaft.aero])" if t["aero"] else "none (no [shaft.aero])"),
        f"{'mode':>4} {'omega rad/s':>12} {'f Hz':>10} {'z = lam L':>10} {'modal mass kg':>14} "
        f"{'phi(L)':>9} {SLOPE_HEAD:>12}",
    ]
    for i in range(t["n_modes"]):
        lines.append(
            f"{i + 1:>4} {t['omega_rad_s'][i]:>12.4f} {t['frequencies_hz'][i]:>10.4f} {t['z'][i]:>10.5f} "
            f"{t['modal_mass_kg'][i]:>14.5f} {t['phi_tip'][i]:>9.4f} {t['phi_tip_slope_1_m'][i]:>12.4f}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ..params import ProblemFileError, find_problem, kind_of, load_club, load_subject, read_toml

    if args.modes is not None and not 1 <= args.modes <= _MAX_MODES:
        raise InputError(f"--modes {args.modes}: must lie in 1..{_MAX_MODES}")
    path = find_problem(args.club)
    _, data = read_toml(path)
    kind = kind_of(data)
    if kind not in ("a club file", "a subject file"):
        what = f"this is {kind}" if kind else "this is no problem file golfswing knows"
        raise ProblemFileError(path, "", f"{what}, not a club or subject file")
    club = load_club(path) if kind == "a club file" else load_subject(path).club
    if args.modes is not None:
        club = replace(club, modes=args.modes)  # only the shapes are solved: d is not read
    stem = Path(str(club.source)).stem if club.source else "club"
    plot = plot_file(args.plot, default_name=f"modes_{stem}.png", force=args.force)
    table = mode_table(club)
    if plot is not None:
        from ..model import club_modes
        from ..plots.shaft import mode_shapes

        mode_shapes(club_modes(club), plot, title=f"{club.name}: assumed modes of the clamped shaft")
    if args.json:
        emit_json(table)
    else:
        print(_text(table))
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0
