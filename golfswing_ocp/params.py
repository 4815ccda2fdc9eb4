"""Typed, immutable problem data read from TOML problem files.

A *subject* is a robot or a golfer: an arm, a wrist, a club, the start of the swing and the
shoulder-torque profile. Every number the paper does not give (SPEC marks them "assumption")
is a key of a problem file with its source in a comment. A club file may leave out five keys,
which then take these defaults (the shipped clubs give all but ``kinematics``):

- ``[shaft] modes``: 2, the paper's two assumed modes (Eqs. 13-23);
- ``[shaft] geometric_stiffening``: true, the physics (SPEC 1: the shaft's axial shortening and
  its centrifugal stiffening; the paper's model, and its shipped clubs, say false);
- ``[shaft] kinematics``: ``"second_order"``, the shortening and T kept to second order in the
  elastic coordinates; ``"fourth_order"`` completes T, V and the shortening to fourth order
  (issue 19: for replays and optimal swings with large deflections; about 6.5x the step's
  operations), only with ``geometric_stiffening = true``;
- ``[impact] ball_mass_kg``: :data:`BALL_MASS_KG`, 45.93 g, the Rules of Golf's limit;
- ``[impact] restitution``: :data:`RESTITUTION`, 0.830, the USGA/R&A limit.
- ``[shaft.aero] air_density_kg_m3``: :data:`AIR_DENSITY_KG_M3`, 1.2, air at 20 degC (a club
  without ``[shaft.aero]`` has no air drag at all: that is the paper's model, not a default).

Nothing else has a default.

All values are stored in SI units (angles in radians); the TOML keys carry their units
(``_kg``, ``_deg`` ...). Validation is strict: an unknown key, a missing key, a non-positive
mass, length or inertia, a NaN or a wrong type raises :class:`ProblemFileError`, which names the
file, the line and the key.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Self

from .errors import InputError
from .shipped import find_shipped_toml, problems_dir

#: The most assumed modes a shaft may have (``[shaft] modes``).
MAX_MODES = 6
#: The values of ``[shaft] kinematics``: the stiffened shaft's shortening and energies kept to
#: second order (the default: the cheap graph) or to fourth order (issue 19: ~6.5x the step's
#: operations, for replays and optimal swings that bend the shaft by ~0.1 m).
KINEMATICS = ("second_order", "fourth_order")
#: Defaults of a club file's optional ``[impact]`` table: the Rules of Golf's limits, a ball of
#: at most 45.93 g (Rule 5-1/Appendix III) and a coefficient of restitution of at most 0.830
#: (the USGA/R&A spring-like-effect limit, measured as a characteristic time of 239 us).
BALL_MASS_KG = 0.04593
RESTITUTION = 0.83
#: The most stations a ``[shaft.profile]`` may list. The finite-element mode solve
#: (:func:`~golfswing_ocp.modes.solve_profile_modes`) puts every station on its mesh of 200
#: elements and holds three dense matrices of ``2 (stations + 200)`` rows: at 1,000 stations
#: about 0.14 GB and 1.5 s (measured), growing as the square in memory; 20,001 stations would
#: need ~39 GB. A measured profile has tens of stations; a finer one is resampled, or this raised.
MAX_PROFILE_STATIONS = 1000
#: The cross-sections of ``[shaft.aero] section`` and the key of the width facing the flow that
#: each takes: a flat bar moving face-on (the robot's, issue 21) and a round tube (golf shafts).
AERO_SECTIONS = {"flat_bar": "width_m", "round_tube": "diameter_m"}
#: Default of ``[shaft.aero] air_density_kg_m3``: dry air at 20 degC and 101.325 kPa, 1.204 kg/m^3
#: (the ideal gas law, R = 287.05 J/(kg K)), to the two figures the drag coefficients warrant.
AIR_DENSITY_KG_M3 = 1.2

__all__ = [
    "AERO_SECTIONS",
    "AIR_DENSITY_KG_M3",
    "Aero",
    "Arm",
    "Club",
    "MAX_MODES",
    "MAX_PROFILE_STATIONS",
    "ProblemFileError",
    "ShaftProfile",
    "Subject",
    "Swing",
    "TableReader",
    "TorqueProfile",
    "Wrist",
    "find_problem",
    "kind_of",
    "line_of",
    "load_club",
    "load_subject",
    "not_a_file",
    "open_problem",
    "problems_dir",
    "read_toml",
    "shipped_subjects",
]


class ProblemFileError(InputError):
    """A problem file is malformed. The message names the file, the line and the key."""

    def __init__(self, path: Path | str, key: str, message: str, line: int | None = None):
        self.path = Path(path)
        self.key = key
        self.line = line
        where = f"{self.path}" + (f", line {line}" if line else "") + (f", key '{key}'" if key else "")
        super().__init__(f"{where}: {message}")


# --------------------------------------------------------------------------------------------
# Locating problem files
# --------------------------------------------------------------------------------------------
def not_a_file(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file (``"does not exist"``, ``"is a directory"`` ...), or None.

    Every reader of problem files asks this first, so that a folder or a device (``/dev/zero``,
    which would be read for ever) is named for what it is rather than reported as missing.
    """
    if path.is_symlink() and not path.exists():
        return f"is a dangling symlink to {os.readlink(path)}"
    if not path.exists():
        return "does not exist"
    if path.is_dir():
        return "is a directory, not a problem file (give a .toml file in it)"
    if not path.is_file():
        return "is not a regular file (a device, pipe or socket), so not a problem file"
    return None


def find_problem(name_or_path: str | Path) -> Path:
    """Resolve ``'H1'``, ``'H1.toml'``, a shipped file's name (``'R_max_head_speed'``, from any
    folder of the shipped tree: :mod:`golfswing_ocp.shipped`) or a path to an existing problem file.

    A path with a folder in it is read as given: one that does not exist is an error, never
    replaced by a shipped file of the same name."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    if len(p.parts) == 1 and (shipped := find_shipped_toml(p.name)):
        return shipped  # a name: the shipped file of that name, in any folder of problems/
    if p.exists() and (reason := not_a_file(p)):
        raise ProblemFileError(p, "", reason)
    if p.is_file():
        raise ProblemFileError(p, "", "is not a TOML problem file (problem files end in .toml)")
    if len(p.parts) > 1:  # a path is read as given, never replaced by a shipped file of its name
        raise ProblemFileError(p, "", "does not exist")
    known = ", ".join(shipped_subjects())
    raise ProblemFileError(p, "", f"no such problem file; shipped subjects are {known}")


def shipped_subjects() -> list[str]:
    """The shipped robot and golfer files' names (``problems/*.toml``), sorted: the one list that
    every message and help text naming them uses."""
    return sorted(q.stem for q in problems_dir().glob("*.toml") if _is_subject_file(q))


def _is_subject_file(path: Path) -> bool:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")).get("kind") in ("robot", "golfer")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


#: How each kind of problem file is recognised by its top level (keys every file of that kind
#: must have), so that a file given to the wrong command is named for what it is.
_FILE_KINDS: dict[str, Callable[[dict[str, Any]], bool]] = {
    "a subject file": lambda d: d.get("kind") in ("robot", "golfer"),
    "a club file": lambda d: {"grip", "shaft", "head"} <= d.keys(),
    "an OCP problem": lambda d: {"horizon", "grid", "torque"} <= d.keys(),
    "a sweep file": lambda d: {"axes", "job"} <= d.keys(),
    "a codegen target file": lambda d: {"deadline", "safety"} <= d.keys(),
    "an impedance settings file": lambda d: {"robot", "driver"} <= d.keys(),
    "an identification settings file": lambda d: "fit" in d,
    "a synthetic-log settings file": lambda d: {"sensors", "swing", "ringdown"} <= d.keys(),
}


def kind_of(data: dict[str, Any]) -> str | None:
    """The kind of problem file ``data`` (parsed TOML) looks like ("a subject file", ...), or None."""
    return next((kind for kind, looks in _FILE_KINDS.items() if looks(data)), None)


# --------------------------------------------------------------------------------------------
# A tiny schema checker that knows where each key stands in the file
# --------------------------------------------------------------------------------------------
def line_of(text: str, table: str, key: str) -> int | None:
    """1-based line of ``key`` inside ``[table]`` (or at top level when table == '')."""
    current = ""
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        m = re.fullmatch(r"\[([^\]]+)\]", line)
        if m:
            current = m.group(1).strip()
            continue
        if current == table and re.match(rf"{re.escape(key)}\s*=", line):
            return i
    return None


_STEM = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")


class TableReader:
    """Reads one TOML table against a schema, raising errors that point into the file."""

    def __init__(self, path: Path, text: str, data: dict[str, Any], table: str = ""):
        self.path, self.text, self.table = path, text, table
        self.data = data
        self.used: set[str] = set()

    def error(self, key: str, message: str) -> ProblemFileError:
        """The error for ``key`` of this table, with the file and the key's line."""
        full = f"{self.table}.{key}" if self.table else key
        return ProblemFileError(self.path, full, message, line_of(self.text, self.table, key))

    def sub(self, table: str) -> Self:
        """The reader of a sub-table (of the same reader class, so extensions carry over)."""
        self.used.add(table)
        if table not in self.data:
            raise ProblemFileError(self.path, table, f"missing table [{table}]")
        value = self.data[table]
        if not isinstance(value, dict):
            raise self.error(table, "must be a table")
        name = f"{self.table}.{table}" if self.table else table
        return type(self)(self.path, self.text, value, name)

    def optional_sub(self, table: str) -> Self | None:
        """The reader of a sub-table, or None where the file leaves it out."""
        return self.sub(table) if self.has(table) else None

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str) -> Any:
        self.used.add(key)
        if key not in self.data:
            full = f"{self.table}.{key}" if self.table else key
            where = f" in [{self.table}]" if self.table else ""
            raise ProblemFileError(self.path, full, f"missing key{where}")
        return self.data[key]

    def number(self, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(key, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(key, f"must be finite, got {v}")
        if positive and v <= 0:
            raise self.error(key, f"must be positive, got {v}")
        if nonneg and v < 0:
            raise self.error(key, f"must be non-negative, got {v}")
        return v

    def numbers(self, key: str, n: int, *, nonneg: bool = False) -> tuple[float, ...]:
        v = self._get(key)
        if not isinstance(v, list) or len(v) != n:
            raise self.error(key, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for item in v:
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.error(key, f"must hold numbers, got {item!r}")
            if not math.isfinite(item) or (nonneg and item < 0):
                raise self.error(key, f"entries must be finite{' and >= 0' if nonneg else ''}, got {item}")
            out.append(float(item))
        return tuple(out)

    def integer(self, key: str, *, minimum: int = 1) -> int:
        """A TOML integer (not a float, not a boolean) of at least ``minimum``."""
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"must be an integer, got {v!r}")
        if v < minimum:
            bound = "positive" if minimum == 1 else f">= {minimum}"
            raise self.error(key, f"must be {bound}, got {v}")
        return v

    def boolean(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, got {v!r}")
        return v

    def trapezoid(self) -> TorqueProfile:
        """A trapezoid torque profile: ``peak_n_m``, ``rise_end_s``, ``hold_end_s``, ``fall_end_s``."""
        torque = TorqueProfile(
            peak=self.number("peak_n_m"),
            rise_end=self.number("rise_end_s", positive=True),
            hold_end=self.number("hold_end_s", positive=True),
            fall_end=self.number("fall_end_s", positive=True),
        )
        if not torque.rise_end <= torque.hold_end <= torque.fall_end:
            raise self.error("hold_end_s", "need rise_end_s <= hold_end_s <= fall_end_s")
        return torque

    def string(self, key: str, choices: tuple[str, ...] | None = None) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise self.error(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {list(choices)}, got {v!r}")
        return v

    def stem(self, key: str) -> str:
        """A name that becomes a file or folder name: a plain stem, never a path.

        Letters, digits, ``_``, ``-`` and ``.`` (not first), at most 100 characters; so a name can
        neither climb out of the output directory (``../x``) nor point elsewhere (``/x``).
        """
        v = self.string(key)
        if not _STEM.fullmatch(v):
            raise self.error(
                key, "must be a plain file-name stem (letters, digits, '_', '-', '.' not first; "
                f"no folders, at most 100 characters), got {v!r}",
            )  # fmt: skip
        return v

    def expect_kind(self, kind: str) -> None:
        """Refuse a file of another kind (``kind`` as in :func:`kind_of`: "an OCP problem", ...)."""
        found = kind_of(self.data)
        if found is not None and found != kind:
            raise ProblemFileError(self.path, "", f"this is {found}, not {kind}")

    def finish(self) -> None:
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            raise self.error(unknown[0], "unknown key")


def read_toml(path: Path) -> tuple[str, dict[str, Any]]:
    """The text and the parsed tables of a TOML file; any defect is a ProblemFileError.

    The file is UTF-8 (TOML's encoding); a byte-order mark, which some editors write, is skipped.
    """
    if (reason := not_a_file(path)) and reason != "does not exist":  # that one: cannot read, below
        raise ProblemFileError(path, "", reason)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProblemFileError(path, "", f"cannot read: {exc.strerror}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ProblemFileError(
            path, "", f"is not UTF-8 text (byte 0x{raw[exc.start]:02x}), so not a TOML problem file", line
        ) from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        what = "not valid TOML" if path.suffix == ".toml" else "not a TOML problem file (they end in .toml)"
        raise ProblemFileError(path, "", f"{what}: {exc}", int(m.group(1)) if m else None) from exc


# --------------------------------------------------------------------------------------------
# The data
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ShaftProfile:
    """A tapered shaft: ``EI`` (N m^2) and mass per length ``rho`` (kg/m), linear between the
    positions ``x`` (m, from the grip end: ``x[0] = 0``, ``x[-1]`` the shaft length)."""

    x: tuple[float, ...]
    ei: tuple[float, ...]
    rho: tuple[float, ...]

    def _mean(self, v: tuple[float, ...]) -> float:
        x = self.x
        return sum(0.5 * (v[k] + v[k + 1]) * (x[k + 1] - x[k]) for k in range(len(x) - 1)) / x[-1]

    @property
    def mean_ei(self) -> float:
        """Length-averaged EI (N m^2)."""
        return self._mean(self.ei)

    @property
    def mean_rho(self) -> float:
        """Length-averaged mass per length (kg/m): shaft mass over length."""
        return self._mean(self.rho)


@dataclass(frozen=True)
class Aero:
    """A club's air drag (``[shaft.aero]`` and ``[head.aero]``; :mod:`golfswing_ocp.aero`).

    ``section`` is one of :data:`AERO_SECTIONS`; ``width`` (m) the width facing the flow (a flat
    bar's width, a round tube's diameter), linear between the positions ``x`` (m from the grip
    end, ``x[-1]`` the shaft's length; a constant width has the two stations ``(0, length)``);
    ``drag_coefficient`` the shaft's cross-flow C_d; ``air_density`` (kg/m^3); ``head_drag_area``
    the head's C_d A (m^2).
    """

    section: str
    x: tuple[float, ...]
    width: tuple[float, ...]
    drag_coefficient: float
    air_density: float
    head_drag_area: float

    def width_at(self, x: Any) -> Any:
        """The width facing the flow (m) at shaft positions ``x`` (m)."""
        import numpy as np

        return np.interp(x, self.x, self.width)


@dataclass(frozen=True)
class Club:
    """A club: rigid handgrip, Euler-Bernoulli shaft, head point mass, sensor body.

    Attributes (SI): grip mass ``m2``, grip inertia about its centre ``J2``, grip length ``a2``,
    grip centre of mass as a fraction of ``a2`` from the wrist, shaft mass per length ``rho``,
    shaft length ``a3``, bending stiffness ``EI``, modal damping ``d`` (N s/m, one per mode),
    head mass ``mR``, head rotary inertia ``JR``, head radius ``R``, sensor body mass ``ms`` (at
    the wrist). Shaft options: ``profile`` (a tapered shaft; then ``rho`` and ``EI`` are its
    length means and the model scales the EI profile by ``EI`` over its mean), the number of
    assumed ``modes`` (1-6) and ``geometric_stiffening`` (the shaft's axial shortening, SPEC 1;
    False is the paper's model) with its ``kinematics`` (one of :data:`KINEMATICS`: the
    shortening kept to second or fourth order). Impact (beyond the paper): the ball's mass
    ``ball_mass`` and the head-ball coefficient of restitution ``restitution`` (see
    :mod:`golfswing_ocp.impact`). Air drag (beyond the paper): ``aero``, None for a club
    without ``[shaft.aero]``, which has no drag.
    """

    name: str
    m2: float
    J2: float
    a2: float
    grip_com_fraction: float
    rho: float
    a3: float
    EI: float
    d: tuple[float, ...]
    mR: float
    JR: float
    R: float
    ms: float
    source: Path | None = None
    profile: ShaftProfile | None = None
    modes: int = 2
    geometric_stiffening: bool = True
    kinematics: str = "second_order"
    ball_mass: float = BALL_MASS_KG
    restitution: float = RESTITUTION
    aero: Aero | None = None

    @property
    def m3(self) -> float:
        """Shaft mass rho * a3."""
        return self.rho * self.a3


@dataclass(frozen=True)
class Arm:
    """A rigid arm rod: mass ``m1``, inertia ``J1`` about the shoulder, length ``a1``, CoM ``l1``."""

    m1: float
    J1: float
    a1: float
    l1: float


@dataclass(frozen=True)
class Wrist:
    """Passive wrist: viscous damping ``c``; stopper angle, stiffness and damping; range bound."""

    c: float
    beta_s: float
    k_s: float
    c_s: float
    beta_min: float


@dataclass(frozen=True)
class Swing:
    """Start state, ball, swing plane and the integrator's step and horizon."""

    theta0: float
    beta0: float
    ball_angle: float
    plane_inclination: float
    gravity: float
    dt: float
    t_max: float

    @property
    def g0(self) -> float:
        """In-plane gravity g sin(alpha)."""
        return self.gravity * math.sin(self.plane_inclination)


@dataclass(frozen=True)
class TorqueProfile:
    """Trapezoidal shoulder torque: 0 -> peak over [0, rise_end], held to hold_end, 0 at fall_end."""

    peak: float
    rise_end: float
    hold_end: float
    fall_end: float

    def __call__(self, t: Any) -> Any:
        """Torque at time(s) ``t`` (numpy broadcasting)."""
        import numpy as np

        return np.interp(
            t,
            [0.0, self.rise_end, self.hold_end, self.fall_end],
            [0.0, self.peak, self.peak, 0.0],
            left=0.0,
            right=0.0,
        )

    def scaled(self, peak: float) -> TorqueProfile:
        return replace(self, peak=peak)


@dataclass(frozen=True)
class Subject:
    """A robot or a golfer with its club: everything one swing needs."""

    name: str
    kind: str
    arm: Arm
    wrist: Wrist
    club: Club
    swing: Swing
    torque: TorqueProfile
    source: Path | None = None

    def with_arm_mass(self, m1: float, inertia: float | None = None) -> Subject:
        """The same subject with another arm mass (uniform-rod inertia unless given)."""
        J1 = m1 * self.arm.a1**2 / 3.0 if inertia is None else inertia
        return replace(self, arm=replace(self.arm, m1=m1, J1=J1))



def open_problem(
    name_or_path: str | Path,
    kind: str | None,
    *,
    reader: type[TableReader] | None = None,
    find: Callable[[str | Path], Path] | None = None,
) -> TableReader:
    """Find a problem file (a path, or a shipped file's name: :func:`find_problem`), read it and
    refuse a file of another kind: the reader of its top level, every later error pointing into it.

    The one opening of every TOML reader of the package (subjects, clubs, sensors, OCP problems,
    sweeps, identification settings).

    Parameters
    ----------
    name_or_path : str or Path
        ``"H1"``, ``"impedance_R.toml"`` or a path.
    kind : str or None
        What the caller reads, as :func:`kind_of` names it (``"a club file"`` ...); None reads a
        file of any kind.
    reader : type, optional
        A :class:`TableReader` subclass with the caller's own key readers (default TableReader).
    find : callable, optional
        How a name becomes a path (default :func:`find_problem`; the OCP and sweep readers pass
        :func:`golfswing_ocp.shipped.find_toml`, which also finds the shipped files of the
        subfolders by name).

    Returns
    -------
    TableReader
        The reader of the file's top level (``reader.path`` is the file found).

    Raises
    ------
    ProblemFileError
        The file is missing, unreadable, not TOML, or of another kind (naming both).

    Examples
    --------
    >>> from golfswing_ocp.params import open_problem
    >>> top = open_problem("H1", "a subject file")
    >>> top.path.name
    'H1.toml'
    """
    path = (find or find_problem)(name_or_path)
    text, data = read_toml(path)
    top = (reader or TableReader)(path, text, data)
    if kind is not None:
        top.expect_kind(kind)
    return top


def load_club(name_or_path: str | Path) -> Club:
    """Read a club file by name (``'club_robot'``) or path (see ``problems/club_robot.toml``).

    Parameters
    ----------
    name_or_path : str or Path
        A shipped club's name (``golfswing list clubs``) or the path of a club file.

    Returns
    -------
    Club
        The grip, shaft (modes, stiffening, kinematics, optional stiffness profile and air drag),
        head, sensor and ball of the file.

    Raises
    ------
    ProblemFileError
        The file is missing, not TOML, not a club file, or a key is missing, mistyped or out of
        range (the message names the file, line and key).

    Examples
    --------
    >>> from golfswing_ocp import load_club
    >>> club = load_club("club_robot")
    >>> club.modes, club.EI   # the robot's shaft: E I of the paper's Table 1, in N m^2
    (2, 4.725)
    """
    top = open_problem(name_or_path, "a club file")
    path = top.path
    name = top.string("name")
    g, s, h, n = top.sub("grip"), top.sub("shaft"), top.sub("head"), top.sub("sensor")
    frac = g.number("com_fraction", positive=True)
    if frac > 1.0:
        raise g.error("com_fraction", f"must lie in (0, 1], got {frac}")
    length = s.number("length_m", positive=True)
    n_modes = s.integer("modes") if s.has("modes") else 2
    if n_modes > MAX_MODES:
        raise s.error("modes", f"must lie in 1..{MAX_MODES}, got {n_modes}")
    # the default is the physics; the paper's files say false (SPEC 1)
    stiffening = s.boolean("geometric_stiffening") if s.has("geometric_stiffening") else True
    kinematics = s.string("kinematics", KINEMATICS) if s.has("kinematics") else KINEMATICS[0]
    if kinematics != KINEMATICS[0] and not stiffening:
        # without the shortening there is nothing to complete: the paper's shaft is exact as it is
        raise s.error("kinematics", f"{kinematics!r} needs geometric_stiffening = true (the shortening "
                      "it completes); the paper's linear shaft has no higher-order kinematics")  # fmt: skip
    profile = _shaft_profile(s, length) if s.has("profile") else None
    imp = top.optional_sub("impact")
    ball_mass = imp.number("ball_mass_kg", positive=True) if imp and imp.has("ball_mass_kg") else BALL_MASS_KG
    restitution = imp.number("restitution", nonneg=True) if imp and imp.has("restitution") else RESTITUTION
    if restitution > 1.0:
        raise imp.error("restitution", f"must lie in [0, 1], got {restitution}")
    if profile is None:
        rho = s.number("mass_per_length_kg_m", positive=True)
        EI = s.number("area_moment_m4", positive=True) * s.number("youngs_modulus_pa", positive=True)
    else:
        rho, EI = profile.mean_rho, profile.mean_ei
    club = Club(
        name=name,
        m2=g.number("mass_kg", positive=True),
        J2=g.number("inertia_kg_m2", positive=True),
        a2=g.number("length_m", positive=True),
        grip_com_fraction=frac,
        rho=rho,
        a3=length,
        EI=EI,
        d=s.numbers("mode_damping_n_s_m", n_modes, nonneg=True),
        mR=h.number("mass_kg", positive=True),
        JR=h.number("inertia_kg_m2", nonneg=True),
        R=h.number("radius_m", positive=True),
        ms=n.number("mass_kg", nonneg=True),
        source=path,
        profile=profile,
        modes=n_modes,
        geometric_stiffening=stiffening,
        kinematics=kinematics,
        ball_mass=ball_mass,
        restitution=restitution,
        aero=_aero(s, h, length),
    )
    for r in (g, s, h, n, top, *((imp,) if imp else ())):
        r.finish()
    return club


def _aero(s: TableReader, h: TableReader, length: float) -> Aero | None:
    """``[shaft.aero]`` with ``[head.aero]``: both or neither (a club without them has no drag)."""
    if not s.has("aero"):
        if h.has("aero"):
            raise ProblemFileError(h.path, "head.aero", "[head.aero] needs [shaft.aero]: a club without "
                                   "[shaft.aero] has no drag", _header_line(h.text, "head.aero"))  # fmt: skip
        return None
    a = s.sub("aero")
    if not h.has("aero"):
        line = _header_line(a.text, "shaft.aero")
        raise ProblemFileError(a.path, "head.aero", "missing table [head.aero] (drag_area_m2, the head's "
                               "C_d A), which [shaft.aero] needs", line)  # fmt: skip
    section = a.string("section", tuple(AERO_SECTIONS))
    key = AERO_SECTIONS[section]
    other = next(k for k in AERO_SECTIONS.values() if k != key)
    if a.has(other):
        raise a.error(other, f"a {section}'s width facing the flow is {key}, not {other}")
    if a.has("profile"):
        if a.has(key):
            raise a.error(key, f"give {key} or [shaft.aero.profile], not both")
        x, width = _aero_profile(a.sub("profile"), key, length)
    elif a.has(key):
        x, width = (0.0, length), (a.number(key, positive=True),) * 2
    else:
        raise a.error(key, f"missing key in [shaft.aero]: a {section} needs {key} (or [shaft.aero.profile])")
    rho = a.number("air_density_kg_m3", positive=True) if a.has("air_density_kg_m3") else AIR_DENSITY_KG_M3
    ha = h.sub("aero")
    aero = Aero(section, x, width, a.number("drag_coefficient", nonneg=True), rho,
                ha.number("drag_area_m2", nonneg=True))  # fmt: skip
    a.finish()
    ha.finish()
    return aero


def _header_line(text: str, table: str) -> int | None:
    """1-based line of the table header ``[table]``, or None."""
    for i, raw in enumerate(text.splitlines(), start=1):
        if raw.split("#", 1)[0].strip().replace(" ", "") == f"[{table}]":
            return i
    return None


def _aero_profile(pr: TableReader, key: str, length: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``[shaft.aero.profile]``: ``x_m`` and the width ``key``, linear between the stations."""
    raw = pr.data.get("x_m")
    count = len(raw) if isinstance(raw, list) and len(raw) >= 2 else 2
    if count > MAX_PROFILE_STATIONS:
        raise pr.error("x_m", f"{count:,} stations is more than {MAX_PROFILE_STATIONS:,}")
    x = pr.numbers("x_m", count, nonneg=True)
    width = pr.numbers(key, count)
    if x[0] != 0.0 or any(b <= a for a, b in zip(x, x[1:], strict=False)):
        raise pr.error("x_m", f"must start at 0 (the grip end) and increase strictly, got {list(x)}")
    if abs(x[-1] - length) > 1e-9 * length:
        raise pr.error("x_m", f"must end at the shaft's length_m = {length}, got {x[-1]}")
    if min(width) <= 0:
        raise pr.error(key, f"entries must be positive, got {list(width)}")
    pr.finish()
    return x[:-1] + (length,), width


_UNIFORM_SHAFT_KEYS = ("mass_per_length_kg_m", "area_moment_m4", "youngs_modulus_pa")


def _shaft_profile(s: TableReader, length: float) -> ShaftProfile:
    """``[shaft.profile]``: x_m, ei_n_m2, mass_per_length_kg_m, instead of the uniform keys."""
    for key in _UNIFORM_SHAFT_KEYS:
        if s.has(key):
            raise s.error(key, "give [shaft.profile] or the uniform shaft's keys, not both")
    pr = s.sub("profile")
    raw = pr.data.get("x_m")
    count = len(raw) if isinstance(raw, list) and len(raw) >= 2 else 2
    if count > MAX_PROFILE_STATIONS:
        gb = 3 * 8 * (2 * (count + 200)) ** 2 / 1e9  # the mode solve's three dense matrices
        raise pr.error("x_m", f"{count:,} stations is more than {MAX_PROFILE_STATIONS:,}: the shaft's "
                       f"finite-element mode solve would need about {gb:,.1f} GB of memory (it grows as "
                       "the square of the count); resample the profile to fewer stations, or raise "
                       "golfswing_ocp.params.MAX_PROFILE_STATIONS")  # fmt: skip
    x = pr.numbers("x_m", count, nonneg=True)
    ei = pr.numbers("ei_n_m2", count)
    rho = pr.numbers("mass_per_length_kg_m", count)
    if x[0] != 0.0 or any(b <= a for a, b in zip(x, x[1:], strict=False)):
        raise pr.error("x_m", f"must start at 0 (the grip end) and increase strictly, got {list(x)}")
    if abs(x[-1] - length) > 1e-9 * length:
        raise pr.error("x_m", f"must end at the shaft's length_m = {length}, got {x[-1]}")
    for key, values in (("ei_n_m2", ei), ("mass_per_length_kg_m", rho)):
        if min(values) <= 0:
            raise pr.error(key, f"entries must be positive, got {list(values)}")
    pr.finish()
    return ShaftProfile(x=x[:-1] + (length,), ei=ei, rho=rho)


def load_subject(name_or_path: str | Path) -> Subject:
    """Read a robot or golfer file by name (``'H1'``) or path.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped subject's name (``golfswing list subjects``) or the path of a subject file; its
        ``club`` key names the club file, relative to the subject file.

    Returns
    -------
    Subject
        The arm, wrist, club (:func:`load_club`), swing table and torque profile of the file.

    Raises
    ------
    ProblemFileError
        The file or its club file is missing, not TOML, of another kind, or a key is missing,
        mistyped or out of range (the message names the file, line and key).

    Examples
    --------
    >>> from golfswing_ocp import load_subject
    >>> h1 = load_subject("H1")
    >>> h1.kind, h1.club.name, h1.arm.m1   # the paper's golfer H1: a 7 kg arm on the robot's club
    ('golfer', 'robot club', 7.0)
    """
    top = open_problem(name_or_path, "a subject file")
    path = top.path
    name = top.string("name")
    kind = top.string("kind", ("robot", "golfer"))
    club_ref = top.string("club")
    club_path = (path.parent / club_ref) if not Path(club_ref).is_absolute() else Path(club_ref)
    if reason := not_a_file(club_path):
        raise top.error("club", f"club file {club_path} {reason}")
    club = load_club(club_path)

    a = top.sub("arm")
    m1 = a.number("mass_kg", positive=True)
    a1 = a.number("length_m", positive=True)
    frac = a.number("com_fraction", positive=True)
    if a.has("inertia_kg_m2") and a.has("inertia_rule"):
        raise a.error("inertia_rule", "give inertia_kg_m2 or inertia_rule, not both")
    if a.has("inertia_rule"):
        a.string("inertia_rule", ("uniform_rod",))
        J1 = m1 * a1**2 / 3.0
    else:
        J1 = a.number("inertia_kg_m2", positive=True)
    arm = Arm(m1=m1, J1=J1, a1=a1, l1=frac * a1)

    w = top.sub("wrist")
    wrist = Wrist(
        c=w.number("damping_n_m_s_rad", nonneg=True),
        beta_s=math.radians(w.number("stopper_angle_deg")),
        k_s=w.number("stopper_stiffness_n_m_rad", positive=True),
        c_s=w.number("stopper_damping_n_m_s_rad", nonneg=True),
        beta_min=math.radians(w.number("beta_min_deg")),
    )
    if wrist.beta_min >= wrist.beta_s:
        raise w.error("beta_min_deg", "must be below stopper_angle_deg")

    s = top.sub("swing")
    swing = Swing(
        theta0=math.radians(s.number("theta0_deg")),
        beta0=math.radians(s.number("beta0_deg")),
        ball_angle=math.radians(s.number("ball_angle_deg")),
        plane_inclination=math.radians(s.number("plane_inclination_deg")),
        gravity=s.number("gravity_m_s2", nonneg=True),
        dt=s.number("dt_s", positive=True),
        t_max=s.number("t_max_s", positive=True),
    )
    if swing.beta0 > wrist.beta_s + 1e-12:
        raise s.error("beta0_deg", "the swing cannot start beyond the stopper (beta0 > beta_s)")

    t = top.sub("torque")
    t.string("profile", ("trapezoid",))
    torque = t.trapezoid()

    for r in (a, w, s, t, top):
        r.finish()
    return Subject(name, kind, arm, wrist, club, swing, torque, source=path)
