"""The project folder: what :func:`generate` writes there, and the marker by which it knows it.

:func:`generate` writes a self-contained C project (the files of :mod:`.emit`, CasADi's C and
the hand-written harness of package data ``csrc/``) with a marker (:data:`MARKER`) listing those
files with their hashes: it writes only into a new or empty folder or one it wrote (unless
forced), regenerating removes the earlier files, programs and objects, and a file edited since
it was written is kept and the generation refused (unless forced).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..cbuild import find_compiler
from ..errors import InputError
from ..impedance import check_velocity_loop
from ..model import Layout
from ..params import ProblemFileError, Subject
from . import emit
from .config import MAX_RUN_S, CodegenConfig, check_kinds, robot_codegen_config, swing_cost

__all__ = ["HARNESS_FILES", "MARKER", "GeneratedCode", "check_project_dir", "generate"]

#: The hand-written C harness shipped as package data (golfswing_ocp/csrc).
HARNESS_FILES = (
    "gs_hw.h",
    "gs_loop.h",
    "gs_loop.c",
    "gs_log.c",
    "gs_sil.h",
    "gs_sil.c",
    "gs_main.c",
    "gs_bench.c",
)
#: The file by which ``generate`` knows a folder as its own: the files it wrote there, one a line,
#: each after the SHA-256 of what it wrote (``sha256sum`` format), so that a file edited since is
#: kept and named instead of replaced.
MARKER = ".golfswing_codegen"
_MARKER_HEAD = "# golfswing codegen project: the files it wrote here. Regenerating replaces them."
#: Every file ``generate`` writes besides its marker, in the marker's order.
_GENERATED = ("gs_generated.c", "gs_generated.h", "gs_config.h", "gs_tables.c", "Makefile", "README.md",
              *HARNESS_FILES)  # fmt: skip


@dataclass(frozen=True)
class GeneratedCode:
    """A generated C project: its directory, files and the names of the generated Functions."""

    directory: Path
    files: tuple[str, ...]
    step_name: str
    init_name: str
    plant_name: str
    golfer: str
    robot: str
    run_ticks: int
    baked: tuple[str, ...]
    parameters: tuple[str, ...]
    #: the plant model's layout, the robot club's own (GS_NX states, GS_NP parameters)
    layout: Layout


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read_marker(out: Path) -> dict[str, set[str | None]] | None:
    """What an earlier :func:`generate` recorded in ``out``'s marker: each file's name and the
    hashes of what it wrote (None for a line of an older marker, which recorded names only), or
    None if no generation marked the folder."""
    try:
        lines = (out / MARKER).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    if not lines or lines[0] != _MARKER_HEAD:
        return None
    marked: dict[str, set[str | None]] = {}
    for line in lines[1:]:
        m = re.fullmatch(r"([0-9a-f]{64})  (.+)", line)
        digest, name = (m.group(1), m.group(2)) if m else (None, line)
        # plain names only: a marker cannot make generate remove anything outside its folder
        if name and name not in (".", "..") and "/" not in name and os.sep not in name:
            marked.setdefault(name, set()).add(digest)
    return marked


def _marker_text(entries: Sequence[tuple[str, str]]) -> bytes:
    return ("\n".join((_MARKER_HEAD, *(f"{digest}  {name}" for name, digest in entries))) + "\n").encode()


def _edited(out: Path, marked: Mapping[str, set[str | None]]) -> tuple[list[str], list[str]]:
    """The files of ``out`` that regenerating would replace but codegen did not write as they are:
    ``(edited, unverifiable)``. Edited: a marked file whose content matches none of its recorded
    hashes, or a file of a generated name that the marker does not list (a user's). Unverifiable:
    a marked file that an older marker recorded without a hash."""
    edited, unverifiable = [], []
    for name in sorted({*marked, *_GENERATED}):
        path = out / name
        if name == MARKER or not (path.is_file() or path.is_symlink()):
            continue  # a missing file loses nothing; regenerating writes it again
        digests = marked.get(name, set())
        if None in digests:
            unverifiable.append(name)
            continue
        try:
            digest = _sha256(path.read_bytes())
        except OSError:
            digest = ""  # unreadable (a dangling symlink): not what codegen wrote
        if digest not in digests:
            edited.append(name)
    return edited, unverifiable


def check_project_dir(out_dir: str | Path, *, force: bool = False) -> tuple[str, ...]:
    """Check, before any work, that :func:`generate` may write into ``out_dir``.

    A missing or empty folder, or one that ``generate`` wrote (it holds :data:`MARKER`) and whose
    files are still what it wrote, may be written; any other non-empty folder, and a folder of
    codegen's whose files were edited since, only with ``force`` (its files of the generated
    names are then replaced, the others kept).

    Returns
    -------
    The files an earlier generation wrote there (empty if none).

    Raises
    ------
    InputError : ``out_dir`` is a file or under one, a non-empty folder that codegen did not
        write, or a folder of codegen's whose files it would replace were edited since (each
        named; their hashes are in the marker).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    if not out.is_dir():
        ancestor = next(p for p in out.absolute().parents if p.exists())
        if not ancestor.is_dir():
            raise InputError(f"{out}: cannot be created ({ancestor} is not a directory)")
        return ()
    marked = _read_marker(out)
    if marked is not None:
        edited, unverifiable = _edited(out, marked)
        if (edited or unverifiable) and not force:
            why = []
            if edited:
                why.append(f"{', '.join(edited)} changed since codegen wrote them (their content matches "
                           f"no hash in {MARKER}; edited, or not codegen's)")  # fmt: skip
            if unverifiable:
                why.append(f"{', '.join(unverifiable)} may have been edited ({MARKER} of an older codegen "
                           "records no hashes)")  # fmt: skip
            raise InputError(
                f"{out}: {'; '.join(why)}: regenerating would replace them, so they are kept and "
                "nothing is written; copy your changes elsewhere, or give --force to replace them"
            )
        return tuple(marked)
    foreign = sorted(p.name for p in out.iterdir())
    if foreign and not force:
        shown = ", ".join(foreign[:4]) + (", ..." if len(foreign) > 4 else "")
        raise InputError(
            f"{out}: the folder is not empty ({shown}) and codegen did not write it (no {MARKER}); "
            "choose a new or empty folder, or give --force to write into it (files of the generated "
            "names are replaced)"
        )
    return ()


def _remove_stale(out: Path, previous: Sequence[str], current: Sequence[str]) -> None:
    """Remove what an earlier generation and its builds left in ``out``: its files, the
    programs and libraries, the objects of every source, so that no product of another golfer
    survives (``make`` would rebuild it, but a program run without ``make`` would not be)."""
    sources = [n for n in (*previous, *current) if n.endswith(".c")]
    objects = (n[:-2] + ext for n in sources for ext in (".o", ".san.o"))
    stale = {*previous, *emit.PRODUCTS, *emit.SANITIZED_PRODUCTS, *objects}
    stale.discard(MARKER)
    for name in sorted(stale):
        path = out / name
        if path.is_file() or path.is_symlink():
            path.unlink()


def generate(
    golfer: Subject,
    robot: Subject,
    out_dir: str | Path,
    config: CodegenConfig | None = None,
    *,
    force: bool = False,
) -> GeneratedCode:
    """Write the C project of ``robot`` emulating ``golfer`` into ``out_dir`` (created).

    The folder gets a marker (:data:`MARKER`: the files written and the hash of each), by which
    a later generation knows it as its own; regenerating there first removes the earlier files,
    the built programs and the objects, but refuses (unless ``force``) when a file it would
    replace is no longer what it wrote (a user's edited Makefile or gs_hw.h is kept and named).

    Parameters
    ----------
    golfer : Subject
        The golfer the robot emulates (its arm and torque profile).
    robot : Subject
        The plant of the software in the loop, on any club the model supports: the plant
        period is its own club's model graph.
    out_dir : str or Path
        A new or empty folder, or one that ``generate`` wrote (see :func:`check_project_dir`).
    config : CodegenConfig, optional
        The real-time target; default ``problems/codegen_<robot>.toml``.
    force : bool
        Also write into a non-empty folder that codegen did not write, or over files of its
        own edited since (files of the generated names are replaced, the stale build products
        removed, the rest kept).

    Returns
    -------
    GeneratedCode
        The folder, the files written and the names of the generated C functions; nothing is
        compiled (``make -C out_dir`` builds it).

    Raises
    ------
    InputError
        ``out_dir`` is a file, a foreign non-empty folder or one whose generated files were
        edited (without ``force``), a golfer as the robot or a robot as the golfer, a config
        for another robot, a swing or a torque profile longer than :data:`MAX_RUN_S`, unstable
        driver gains, a golfer the controller refuses (see
        :func:`~golfswing_ocp.impedance.build_controller`).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from golfswing_ocp import generate, load_subject
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     code = generate(load_subject("H1"), load_subject("R"), Path(tmp) / "c_H1_R")
    ...     on_disk = all((code.directory / name).is_file() for name in code.files)
    >>> on_disk, "Makefile" in code.files, "gs_config.h" in code.files
    (True, True, True)
    """
    out = Path(out_dir)
    previous = check_project_dir(out, force=force)
    check_kinds(golfer, robot)
    cfg = robot_codegen_config(robot) if config is None else config
    if cfg.duration_s > MAX_RUN_S:
        line = cfg.notes.get("run.duration_s", (None, ""))[0]
        why = swing_cost(cfg.duration_s, cfg.impedance.sensors.sample_rate_hz)
        raise ProblemFileError(cfg.source, "run.duration_s", why, line)
    emit.check_torque_table(golfer, cfg)
    layout = emit.plant_layout(robot)  # any club the model supports: the plant is the truer model
    if cfg.robot != robot.name:
        raise ProblemFileError(
            cfg.source, "robot", f"this file is for robot {cfg.robot!r}, not {robot.name!r}"
        )
    check_velocity_loop(robot, cfg.impedance)
    cc = find_compiler() or "cc"
    fns = emit.functions(golfer, robot, cfg.impedance)
    explained = emit.baked_and_parameters(golfer, robot, cfg)
    texts = {
        "gs_config.h": emit.config_header(golfer, robot, cfg, fns),
        "gs_tables.c": emit.tables_source(golfer, robot, cfg),
        "Makefile": emit.makefile(golfer, robot, cc),
        "README.md": emit.readme(golfer, robot, cfg, fns, explained, MARKER),
    }
    src = resources.files("golfswing_ocp") / "csrc"
    for name in HARNESS_FILES:
        texts[name] = (src / name).read_text(encoding="utf-8")
    parts = {**emit.casadi_sources(fns), **{name: text.encode() for name, text in texts.items()}}
    contents = {name: parts[name] for name in _GENERATED}  # the names the check knew before the work
    files = tuple(contents)
    entries = [(name, _sha256(data)) for name, data in contents.items()]
    out.mkdir(parents=True, exist_ok=True)
    # The marker first, with the hashes of the earlier generation's files and of this one's: a
    # generation that fails half-way leaves a folder still known as its own, each file either
    # the earlier one or this one's (a user's edit, kept under --force, is still detected).
    earlier = [(n, d) for n, ds in (_read_marker(out) or {}).items() for d in sorted(ds - {None})]
    (out / MARKER).write_bytes(_marker_text([*earlier, *entries]))
    _remove_stale(out, previous, files)
    for name, data in contents.items():
        path = out / name
        if path.is_symlink():  # a link (forced over a user's) is replaced, never written through
            path.unlink()
        path.write_bytes(data)
    (out / MARKER).write_bytes(_marker_text(entries))
    return GeneratedCode(
        directory=out,
        files=(*files, MARKER),
        step_name=fns["step"].name(),
        init_name=fns["init"].name(),
        plant_name=fns["plant"].name(),
        golfer=golfer.name,
        robot=robot.name,
        run_ticks=cfg.run_ticks,
        baked=tuple(what for what, _ in explained[0]),
        parameters=tuple(what for what, _ in explained[1]),
        layout=layout,
    )
