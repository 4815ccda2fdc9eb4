"""``golfswing reproduce``: the paper's figures and tables into one directory."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import InputError
from ._common import check_link, output_dir

#: written into --out: the files there of reproduce's names are its own and may be replaced
MARKER = ".golfswing_reproduce"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's figures and tables",
        description="Simulate R and H1-H3 and write Figs. 10-11, swing pictures and the summary table; "
        "swing them again with centrifugal stiffening (beyond the paper) and write the paper-vs-stiffened "
        "table and figure; run the impedance-controlled robot emulating H1-H3 and write Figs. 12-14 and "
        "their error table.",
    )
    p.add_argument(
        "--out", type=Path, default=Path("out"), help="output directory, created if missing (default ./out)"
    )
    p.add_argument("--force", action="store_true",
                   help="replace files of reproduce's names in a folder it did not write")  # fmt: skip
    p.set_defaults(func=run)


def planned_files(subjects: tuple[str, ...], golfers: tuple[str, ...], figures: dict[str, int]) -> list[str]:
    """Every file name ``reproduce`` writes, known before any work (``run`` writes no other)."""
    names = ["fig10_torques.png", "fig11_swing_motions.png", *(f"swing_{n}.png" for n in subjects)]
    names += ["summary.txt", "summary.json", "shaft_stiffening.png", "shaft_stiffening.txt",
              "shaft_stiffening.json", "ocp_paper_vs_stiffened.png", "ocp_paper_vs_stiffened.txt",
              "ocp_paper_vs_stiffened.json", "shaft_drag.png", "shaft_drag.txt",
              "shaft_drag.json"]  # fmt: skip
    for g in golfers:
        names += [f"fig{figures[g]}_{g}_impedance_errors.png", f"impedance_sampling_{g}.png",
                  f"impedance_motion_{g}.png"]  # fmt: skip
    return [*names, "impedance_table.txt", "impedance_table.json"]


def check_out(out: Path, names: list[str], force: bool) -> None:
    """Refuse, before the work, to replace files of ``names`` in a folder reproduce did not write
    (it holds no :data:`MARKER`) unless ``force``, and to write through a symlink that leads
    outside ``out`` whatever ``force``."""
    for n in (*names, MARKER):
        check_link(out / n, option="--out")
    if force or (out / MARKER).is_file():
        return
    clash = [n for n in names if (out / n).exists()]
    if clash:
        shown = ", ".join(clash[:4]) + (", ..." if len(clash) > 4 else "")
        raise InputError(f"--out {out}: would replace {shown}, which golfswing reproduce did not write "
                         f"there (no {MARKER}); give --force or another --out")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    out = output_dir(args.out)  # before the imports, which take seconds
    from ..paper import (
        ERROR_FIGURE_CASES,
        ERROR_FIGURES,
        GOLFERS,
        SAMPLING_CASES,
        SUBJECTS,
        emulate_cases,
        fig11_observation,
        format_emulation_table,
        format_stiffening_table,
        format_table,
        simulate_cases,
        stiffening_study,
        summary_rows,
    )
    from ..params import load_subject
    from ..plots import impedance, shaft, swing

    planned = planned_files(SUBJECTS, GOLFERS, ERROR_FIGURES)
    check_out(out, planned, args.force)
    (out / MARKER).write_text("# golfswing reproduce wrote the paper's figures and tables here; "
                              "running it again replaces them.\n")  # fmt: skip
    written: list[Path] = []

    def save(fig, name: str) -> None:
        fig.savefig(out / name, dpi=120)
        written.append(out / name)

    subjects = {n: load_subject(n) for n in SUBJECTS}
    results = simulate_cases(SUBJECTS)
    save(swing.fig10_torques([subjects[g] for g in GOLFERS]), "fig10_torques.png")
    save(swing.fig11_motions({g: results[g] for g in GOLFERS}), "fig11_swing_motions.png")
    for n in SUBJECTS:
        save(swing.stroboscope(subjects[n], results[n]), f"swing_{n}.png")
    rows = summary_rows(results)
    observation = fig11_observation(results)
    text = format_table(rows) + "\n\n" + _observation_text(observation) + "\n"
    (out / "summary.txt").write_text(text)
    (out / "summary.json").write_text(json.dumps({"swings": rows, "fig11": observation}, indent=2))
    written += [out / "summary.txt", out / "summary.json"]
    print(text)

    # beyond the paper (issue 12): the same swings with the shaft's centrifugal stiffening
    stiff = stiffening_study(SUBJECTS, paper_results=results)
    save(shaft.stiffening_figure(stiff), "shaft_stiffening.png")
    stiff_text = (
        "Paper model vs with centrifugal stiffening ([shaft] geometric_stiffening = true, all else the "
        "file's; 'change' = stiffened - paper):\n" + format_stiffening_table(stiff.rows)
    )
    (out / "shaft_stiffening.txt").write_text(stiff_text + "\n")
    (out / "shaft_stiffening.json").write_text(json.dumps({"rows": stiff.rows}, indent=2))
    written += [out / "shaft_stiffening.txt", out / "shaft_stiffening.json"]
    print(stiff_text + "\n")

    # issue 21: the paper's model, the truer shaft, and the truer shaft with air drag
    from ..dragstudy import drag_study, format_drag_table
    from ..plots.drag import drag_figure

    drag = drag_study(SUBJECTS, paper_results=results)
    save(drag_figure(drag), "shaft_drag.png")
    drag_text = ("Paper model, truer shaft (geometric_stiffening = true) and truer shaft with the air "
                 "drag of club_robot_aero.toml ([shaft.aero], [head.aero]):\n"
                 + format_drag_table(drag.rows))  # fmt: skip
    (out / "shaft_drag.txt").write_text(drag_text + "\n")
    (out / "shaft_drag.json").write_text(json.dumps({"rows": drag.rows}, indent=2))
    written += [out / "shaft_drag.txt", out / "shaft_drag.json"]
    print(drag_text + "\n")

    # issue 19: is the paper model's optimal torque still optimal on the truer shaft?
    from ..ocp.shaftcompare import compare_shafts, format_comparison
    from ..plots.ocp import plot_shaft_comparison

    compared = compare_shafts()
    save(plot_shaft_comparison(compared), "ocp_paper_vs_stiffened.png")
    ocp_rows = [c.row() for c in compared]
    ocp_text = ("Optimal torque: paper shaft vs truer (stiffened) shaft, same bounds; the paper optimum's "
                "torque replayed on the stiffened shaft (its speed against the stiffened optimum):\n"
                + format_comparison(ocp_rows))  # fmt: skip
    (out / "ocp_paper_vs_stiffened.txt").write_text(ocp_text + "\n")
    (out / "ocp_paper_vs_stiffened.json").write_text(json.dumps({"rows": ocp_rows}, indent=2))
    written += [out / "ocp_paper_vs_stiffened.txt", out / "ocp_paper_vs_stiffened.json"]
    print(ocp_text + "\n")

    study = emulate_cases(GOLFERS)
    for g in GOLFERS:
        number = ERROR_FIGURES[g]
        save(
            impedance.error_figure(g, study.errors(g, ERROR_FIGURE_CASES), robot=study.robot, number=number),
            f"fig{number}_{g}_impedance_errors.png",
        )
        save(
            impedance.error_figure(
                g, study.errors(g, SAMPLING_CASES), robot=study.robot,
                subject=f"anti-aliased vs point-sampled forces (beyond the paper; cf. Fig. {number})",
            ),
            f"impedance_sampling_{g}.png",
        )  # fmt: skip
        save(
            impedance.motion_figure(g, study.curves[g]["default"], robot=study.robot, number=number),
            f"impedance_motion_{g}.png",
        )
    table_text = format_emulation_table(study.rows)
    written += [out / "impedance_table.txt", out / "impedance_table.json"]
    (out / "impedance_table.txt").write_text(table_text + "\n")
    table = {"rows": study.rows, "files": [str(f) for f in written]}
    (out / "impedance_table.json").write_text(json.dumps(table, indent=2))
    print(f"Impedance control, robot {study.robot} emulating the golfers (Figs. 12-14):")
    print(table_text)
    print("\nwrote " + ", ".join(str(p) for p in written))
    return 0


def _observation_text(obs: dict) -> str:
    pr = obs["pairs"]
    verdict = "holds" if obs["holds"] else "does NOT hold"
    return (
        f"Fig. 11 observation {verdict} (max |wrist cock difference| over 0-{obs['window_s'][1]:.3f} s): "
        f"H1-H2 {pr['H1-H2']['club_max_deg']:.2f} deg, H1-H3 {pr['H1-H3']['club_max_deg']:.2f} deg, "
        f"H2-H3 {pr['H2-H3']['club_max_deg']:.2f} deg; arm angles differ by up to "
        f"{max(v['arm_max_deg'] for v in pr.values()):.2f} deg."
    )
