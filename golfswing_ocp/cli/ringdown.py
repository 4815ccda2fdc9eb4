"""``golfswing ringdown LOG``: natural frequencies and damping ratios of a free decay."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ._common import add_plot, emit_json, plot_file, wrote

if TYPE_CHECKING:
    from ..ringdown import RingdownFit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ringdown",
        help="frequencies and damping ratios from a ring-down log",
        description="Fit a sum of damped sinusoids to a free-vibration log (kind: ringdown) and, "
        "for a known club, convert the damping ratios to the model's modal damping d_i.",
    )
    p.add_argument("log", type=Path, help="a golfswing-log/1 ring-down log (CSV)")
    p.add_argument(
        "--club",
        help="club or subject problem file to compare with (default: the log's subject, if it is one)",
    )
    p.add_argument(
        "--modes",
        type=int,
        help="modes to fit (default: as many as the club has; the settings' n_modes for no club); "
        "at most the club's, for a record that shows fewer",
    )
    p.add_argument(
        "--settings", default="identify_ringdown", help="settings problem file (default: identify_ringdown)"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_plot(p, "the fit and its residual")
    p.set_defaults(func=run)


def _first_non_finite(obj: object, where: str = "") -> tuple[str, float] | None:
    """The key path and value of the first NaN or infinity in a JSON-ready payload, if any."""
    if isinstance(obj, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in obj.items())
    elif isinstance(obj, list | tuple):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(obj))
    elif isinstance(obj, float) and not math.isfinite(obj):
        return where, obj
    else:
        return None
    for key, value in items:
        found = _first_non_finite(value, key)
        if found is not None:
            return found
    return None


def _text(fit: RingdownFit, model: dict | None) -> str:
    pct = int(round(100 * fit.confidence))
    lines = [f"fit from t = {fit.t0:.4g} s, {int(fit.mask.sum())} samples of {fit.column}"
             f"{' (resampled)' if fit.resampled else ''}"]  # fmt: skip
    lines.append(f"{'mode':<5} {'f_n (Hz)':>12} {pct} % interval{'':<14} {'zeta':>11} {pct} % interval")
    for i, (f, z) in enumerate(zip(fit.frequencies_hz, fit.damping_ratios, strict=True)):
        fl, fh = fit.frequencies_ci[i]
        zl, zh = fit.damping_ci[i]
        lines.append(f"{i + 1:<5} {f:>12.6g} [{fl:.6g}, {fh:.6g}]   {z:>11.4g} [{zl:.4g}, {zh:.4g}]")
    lines.append(
        f"residual rms {fit.residual_rms:.3g}, Ljung-Box p {fit.whiteness.p_value:.2g} "
        f"(zeta se: Newey-West {', '.join(f'{v:.2g}' for v in fit.damping_se_hac)}, white-noise "
        f"{', '.join(f'{v:.2g}' for v in fit.damping_se_white)}; the larger is used)"
    )
    if model is not None:
        f_model = ", ".join(f"{v:.4g}" for v in model["model_frequencies_hz"])
        ratio = ", ".join(f"{v:.4f}" for v in model["frequency_ratio_measured_to_model"])
        lines.append(f"club {model['club']}: model frequencies {f_model} Hz, measured/model {ratio}")
        lines.append("modal damping d_i = 2 zeta_i omega_i m_i: " + ", ".join(
            f"d{i + 1} = {d:.4g} [{ci[0]:.4g}, {ci[1]:.4g}] N s/m" if d is not None
            else f"d{i + 1} not derived"
            for i, (d, ci) in enumerate(zip(model["d_n_s_m"], model["d_ci_n_s_m"], strict=True))
        ))  # fmt: skip
        lines.extend(f"warning: {w['message']}" for w in model["warnings"])
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ..logs import read_log
    from ..ringdown import (
        NonUniformSamplingWarning,
        identify_ringdown,
        load_ringdown_settings,
        log_club,
        modal_damping,
        resolve_club,
        settings_for_club,
    )
    from ..shipped import find_log

    plot = plot_file(args.plot, default_name=f"{args.log.stem}_fit.png", force=args.force)
    log = read_log(find_log(args.log))  # a shipped log by its name, from any folder
    club = resolve_club(args.club) if args.club is not None else log_club(log)
    settings = settings_for_club(load_ringdown_settings(args.settings), club, args.modes)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NonUniformSamplingWarning)
        fit = identify_ringdown(log, settings)
    for w in caught:  # one plain line on stderr, not Python's source-line format
        print(f"warning: {w.message}", file=sys.stderr)
    for w in fit.warnings:
        print(f"warning: {w['message']}", file=sys.stderr)
    model = None
    if club is not None:
        model = modal_damping(fit, club, max_frequency_ratio=settings.max_frequency_ratio)
    warned = fit.warnings + (model["warnings"] if model is not None else [])
    # the whole result first, checked, then exactly one document (text or JSON) and the figure
    payload = fit.as_dict() | ({"model": model} if model is not None else {}) | {"warnings": warned}
    bad = _first_non_finite(payload)
    if bad is not None:
        raise InputError(
            f"{args.log}: the fit's {bad[0]} is {bad[1]}: the fit of this record is degenerate "
            f"(settings {settings.source}); nothing is reported"
        )
    if plot is not None:
        from ..plots.identify import ringdown_figure

        ringdown_figure(fit, plot, unit=log.units.get(fit.column))
    if args.json:
        emit_json(payload)
    else:
        print(_text(fit, model))
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0
