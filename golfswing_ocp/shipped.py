"""The files that ship with golfswing_ocp, found by name from any directory.

A checkout keeps them at the repository root (``problems/``, ``data/``); a wheel carries the same
trees inside the package (``pyproject.toml``'s ``force-include``). Every command that takes a
problem file or a log accepts a shipped one by its name (``R_max_head_speed``,
``swing_R_noisy``), as subjects always were, and ``golfswing list`` shows what ships.

Categories (:data:`CATEGORIES`) are recognised by what a file is, not by its folder: a TOML file's
kind comes from its top level (:func:`golfswing_ocp.params.kind_of`), a log's from its header
(``kind`` of golfswing-log/1). Names are unique across the shipped tree (a test holds it), so a
name never picks one of two files silently.

Examples
--------
>>> from golfswing_ocp.shipped import find_log, shipped_files
>>> "R_max_head_speed" in shipped_files("problems")
True
>>> find_log("swing_R_noisy").name
'swing_R_noisy.csv'
"""

from __future__ import annotations

import tomllib
from functools import lru_cache
from pathlib import Path

from .errors import InputError

__all__ = [
    "CATEGORIES", "data_dir", "describe", "find_log", "find_shipped_toml", "find_toml",
    "problems_dir", "shipped_files",
]  # fmt: skip

#: What ``golfswing list`` can show, and the kind of file each category holds.
CATEGORIES: dict[str, str] = {
    "subjects": "robot and golfer files (golfswing simulate R)",
    "clubs": "club files ([grip], [shaft], [head]; golfswing modes club_robot)",
    "problems": "optimal-torque problems (golfswing optimize R_max_head_speed)",
    "sweeps": "sweep files (golfswing sweep demo)",
    "settings": "settings of identification, synthetic logs, impedance control and code generation",
    "logs": "logged swings and ring-downs (golfswing identify swing_R_noisy)",
}

_HEADER_LINES = 40  # a log's header is its first lines; the samples need not be read to list it

_ABOUT_LINES = 3  # a file's one-line description: at most its first comment's three lines

_TOML_KINDS = {
    "a subject file": "subjects",
    "a club file": "clubs",
    "an OCP problem": "problems",
    "a sweep file": "sweeps",
    "a codegen target file": "settings",
    "an impedance settings file": "settings",
    "an identification settings file": "settings",
    "a synthetic-log settings file": "settings",
}


def _shipped_root(folder: str) -> Path:
    here = Path(__file__).resolve().parent
    for candidate in (here / folder, here.parent / folder):  # wheel: inside the package; checkout: root
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"no {folder}/ directory next to {here}: the installation is incomplete")


def problems_dir() -> Path:
    """The directory of the shipped problem files."""
    return _shipped_root("problems")


def data_dir() -> Path:
    """The directory of the shipped logs (``data/``)."""
    return _shipped_root("data")


def _toml_category(path: Path) -> str | None:
    from .params import kind_of  # params imports this module's problems_dir

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # a shipped file that does not parse is the shipped-files test's to report
    return _TOML_KINDS.get(kind_of(data) or "")


def _log_header(path: Path) -> dict[str, str]:
    """The ``# key: value`` header of a golfswing-log/1 file, without reading its samples
    (empty when the file is not such a log)."""
    try:
        with path.open(encoding="utf-8") as f:
            head = [f.readline() for _ in range(_HEADER_LINES)]
    except (OSError, UnicodeDecodeError):
        return {}
    if "golfswing-log/1" not in head[0]:
        return {}
    pairs = (line[1:].partition(":") for line in head if line.startswith("#"))
    return {key.strip(): value.strip() for key, sep, value in pairs if sep}


@lru_cache(maxsize=1)
def _catalogue() -> dict[str, dict[str, Path]]:
    out: dict[str, dict[str, Path]] = {c: {} for c in CATEGORIES}
    for path in sorted(problems_dir().rglob("*.toml")):
        if category := _toml_category(path):
            out[category][path.stem] = path
    for path in sorted(data_dir().rglob("*.csv")):
        if "kind" in _log_header(path):
            out["logs"][path.stem] = path
    return out


def shipped_files(category: str) -> dict[str, Path]:
    """The shipped files of ``category`` (a key of :data:`CATEGORIES`), by name, sorted.

    Parameters
    ----------
    category : str
        ``"subjects"``, ``"clubs"``, ``"problems"``, ``"sweeps"``, ``"settings"`` or ``"logs"``.

    Returns
    -------
    dict of str to Path
        Each shipped file's name (its stem) and path, sorted by path; a new dict per call.

    Raises
    ------
    ValueError
        ``category`` is not one of :data:`CATEGORIES`.

    Examples
    --------
    >>> from golfswing_ocp import shipped_files
    >>> subjects = shipped_files("subjects")
    >>> "H1" in subjects, subjects["H1"].name, "demo" in shipped_files("sweeps")
    (True, 'H1.toml', True)
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}")
    return dict(_catalogue()[category])


def find_shipped_toml(name: str) -> Path | None:
    """The shipped TOML file called ``name`` (with or without ``.toml``), or None."""
    stem = name.removesuffix(".toml")
    return next((files[stem] for c, files in _catalogue().items() if c != "logs" and stem in files), None)


def find_toml(name_or_path: str | Path) -> Path:
    """A TOML path as given, or, when it names no file and has no folder in it, the shipped file of
    that name (``R_max_head_speed`` or ``R_max_head_speed.toml``); a path with a folder, or a name
    that ships nothing, is returned as given for its reader to report."""
    path = Path(name_or_path)
    if path.exists() or len(path.parts) != 1:
        return path
    return find_shipped_toml(path.name) or path


def find_log(name_or_path: str | Path) -> Path:
    """A log path as given, or, when it names no file and has no folder in it, the shipped log of
    that name (``swing_R_noisy`` or ``swing_R_noisy.csv``).

    A path with a folder is never replaced by a shipped file of the same name: the path is
    returned as given and its reader reports it missing.

    Parameters
    ----------
    name_or_path : str or Path
        A log's path, or the name of a shipped log (``golfswing list logs``).

    Returns
    -------
    Path
        The path as given, or the shipped log's.

    Raises
    ------
    InputError
        a bare name that is neither a file here nor a shipped log (the message lists the shipped ones).

    Examples
    --------
    >>> from golfswing_ocp import InputError, find_log
    >>> find_log("swing_R_noisy").name
    'swing_R_noisy.csv'
    >>> find_log("my_logs/swing.csv").as_posix()   # a path with a folder: as given, for its reader
    'my_logs/swing.csv'
    >>> try:
    ...     find_log("swing_X")
    ... except InputError as exc:
    ...     print("swing_R_noisy" in str(exc))   # the message lists the shipped logs
    True
    """
    path = Path(name_or_path)
    if path.exists() or len(path.parts) != 1:
        return path
    logs = shipped_files("logs")
    if (stem := path.name.removesuffix(".csv")) in logs:
        return logs[stem]
    raise InputError(f"{path}: no such file here, and no shipped log of that name; shipped logs are "
                     f"{', '.join(logs)} (golfswing list logs)")  # fmt: skip


def describe(path: Path) -> str:
    """One line about a shipped file: a log's kind and subject, a TOML file's ``description``
    key, else its first comment line."""
    if path.suffix == ".csv":
        header = _log_header(path)
        return f"{header.get('kind', '?')} log of {header.get('subject', 'an unnamed subject')}"
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        data = {}
    if isinstance(data.get("description"), str):
        return data["description"]
    sentence = []  # the first comment's sentence, which may run over a few lines
    for line in text.splitlines():
        if not line.startswith("#") or not (words := line.lstrip("# ").strip()):
            if sentence:
                break
            continue
        sentence.append(words)
        if words.endswith((".", ":")) or len(sentence) == _ABOUT_LINES:
            break
    return " ".join(sentence).removesuffix(":")
