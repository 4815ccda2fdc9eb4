"""``golfswing identify LOG.csv``: damping (and more) from a logged swing, with intervals."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from ._common import add_plot, emit_json, plot_file, wrote

if TYPE_CHECKING:
    from ..identify import SwingFit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="identify damping (c, d1, d2, ...) from a swing log",
        description="Output-error least squares over a logged swing (golfswing-log/1), multiple "
        "shooting on the model graph, with standard errors, 95 % intervals, correlations and "
        "an identifiability verdict.",
    )
    p.add_argument("log", type=Path, help="a golfswing-log/1 swing log (CSV)")
    p.add_argument("--params", help="comma-separated parameters to estimate (default: the settings file's)")
    p.add_argument(
        "--settings", default="identify_swing", help="settings problem file (default: identify_swing)"
    )
    p.add_argument("--backend", choices=("auto", "vm", "compiled"), default="auto",
                   help="CasADi's VM or the generated C of the fit's interval (compiled once, then "
                   "cached); auto: the C where a compiler is found and the build takes minutes at "
                   "most, else the VM")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_plot(p, "measured vs fitted channels")
    p.set_defaults(func=run)


def _text(fit: SwingFit) -> str:
    lines = [f"subject {fit.subject}, channels {', '.join(fit.channels)}"]
    if fit.unused_columns:
        lines.append(
            f"columns not used (not outputs of the open-loop model): {', '.join(fit.unused_columns)}"
        )
    pct = int(round(100 * fit.confidence))
    lines.append(f"{'param':<6} {'estimate':>12} {'std error':>12}   {pct} % interval")
    for n in fit.names:
        lo, hi = fit.ci95[n]
        if n in fit.unidentifiable:
            lines.append(f"{n:<6} {'unidentifiable':>12} {'':>12}   ({fit.reasons[n]})")
        else:
            lines.append(
                f"{n:<6} {fit.fit_values[n]:>12.6g} {fit.std_errors[n]:>12.3g}   [{lo:.6g}, {hi:.6g}]"
            )
    if len(fit.names) > 1:
        lines.append("correlation: " + "; ".join(
            f"{a}-{b} {fit.correlation[i, j]:+.3f}"
            for i, a in enumerate(fit.names) for j, b in enumerate(fit.names) if j > i
        ))  # fmt: skip
    lines.append("residual sigma: " + ", ".join(f"{c} {v:.3g}" for c, v in fit.sigma.items()))
    lines.append(
        "whiteness (Ljung-Box p): " + ", ".join(f"{c} {w.p_value:.2g}" for c, w in fit.whiteness.items())
    )
    lines.append(
        f"cost {fit.cost:.6g}, s^2 {fit.s2:.4g}, {fit.iterations} iterations"
        f"{'' if fit.converged else ' (NOT converged)'}, {fit.solve_time_s:.2f} s"
        f" (CasADi t_wall {fit.casadi_t_wall_s:.2f} s)"
    )
    if fit.suggestion:
        lines.append(f"to identify the rest: {fit.suggestion}")
    offsets = (
        f"; zero offsets of {', '.join(fit.nuisance_offsets)} estimated as nuisances"
        if fit.nuisance_offsets
        else ""
    )
    lines.append(f"angle_quantiser {fit.angle_quantiser}{offsets}")
    lines.append(f"intervals: {fit.covariance_method}")
    lines.extend(f"warning: {w['message']}" for w in fit.warnings)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ..identify import identify_swing, load_identify_settings
    from ..logs import read_log
    from ..shipped import find_log

    plot = plot_file(args.plot, default_name=f"{args.log.stem}_fit.png", force=args.force)
    settings = load_identify_settings(args.settings)
    if args.params is not None:
        settings = settings.with_params(args.params.split(","))
    log = read_log(find_log(args.log))  # a shipped log by its name, from any folder
    fit = identify_swing(log, settings, backend=args.backend)
    if plot is not None:
        from ..plots.identify import swing_fit_figure

        swing_fit_figure(fit, plot)
    if args.json:
        emit_json(fit.as_dict())
    else:
        print(_text(fit))
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0
