"""Typed, immutable problem data read from TOML problem files.

A *subject* is a robot or a golfer: an arm, a wrist, a club, the start of the swing and the
shoulder-torque profile. Every number the paper does not give (SPEC marks them "assumption")
is a key of a problem file with its source in a comment; nothing here supplies a default for
physics.

All values are stored in SI units (angles in radians); the TOML keys carry their units
(``_kg``, ``_deg`` ...). Validation is strict: an unknown key, a missing key, a non-positive
mass, length or inertia, a NaN or a wrong type raises :class:`ProblemFileError`, which names the
file, the line and the key.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Self

from .errors import InputError

__all__ = [
    "Arm",
    "Club",
    "ProblemFileError",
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
    "problems_dir",
    "read_toml",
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
def problems_dir() -> Path:
    """The directory of the shipped problem files (wheel: inside the package; source: repo root)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "problems", here.parent / "problems"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"no problems/ directory next to {here}")


def find_problem(name_or_path: str | Path) -> Path:
    """Resolve ``'H1'``, ``'H1.toml'`` or a path to an existing problem file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    stem = p.name if p.suffix == ".toml" else f"{p.name}.toml"
    candidate = problems_dir() / stem
    if candidate.is_file():
        return candidate
    if p.is_dir():
        raise ProblemFileError(p, "", "is a directory, not a problem file (give a .toml file in it)")
    if p.is_file():
        raise ProblemFileError(p, "", "is not a TOML problem file (problem files end in .toml)")
    known = sorted(q.stem for q in problems_dir().glob("*.toml") if _is_subject_file(q))
    raise ProblemFileError(p, "", f"no such problem file; shipped subjects are {', '.join(known)}")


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
    if path.is_dir():
        raise ProblemFileError(path, "", "is a directory, not a problem file (give a .toml file in it)")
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
class Club:
    """A club: rigid handgrip, uniform Euler-Bernoulli shaft, head point mass, sensor body.

    Attributes (SI): grip mass ``m2``, grip inertia about its centre ``J2``, grip length ``a2``,
    grip centre of mass as a fraction of ``a2`` from the wrist, shaft mass per length ``rho``,
    shaft length ``a3``, bending stiffness ``EI``, modal damping ``d`` (N s/m), head mass ``mR``,
    head rotary inertia ``JR``, head radius ``R``, sensor body mass ``ms`` (at the wrist).
    """

    name: str
    m2: float
    J2: float
    a2: float
    grip_com_fraction: float
    rho: float
    a3: float
    EI: float
    d: tuple[float, float]
    mR: float
    JR: float
    R: float
    ms: float
    source: Path | None = None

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


def load_club(path: str | Path) -> Club:
    """Read a club file (see ``problems/club_robot.toml``)."""
    path = Path(path)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    top.expect_kind("a club file")
    name = top.string("name")
    g, s, h, n = top.sub("grip"), top.sub("shaft"), top.sub("head"), top.sub("sensor")
    frac = g.number("com_fraction", positive=True)
    if frac > 1.0:
        raise g.error("com_fraction", f"must lie in (0, 1], got {frac}")
    club = Club(
        name=name,
        m2=g.number("mass_kg", positive=True),
        J2=g.number("inertia_kg_m2", positive=True),
        a2=g.number("length_m", positive=True),
        grip_com_fraction=frac,
        rho=s.number("mass_per_length_kg_m", positive=True),
        a3=s.number("length_m", positive=True),
        EI=s.number("area_moment_m4", positive=True) * s.number("youngs_modulus_pa", positive=True),
        d=s.numbers("mode_damping_n_s_m", 2, nonneg=True),  # type: ignore[arg-type]
        mR=h.number("mass_kg", positive=True),
        JR=h.number("inertia_kg_m2", nonneg=True),
        R=h.number("radius_m", positive=True),
        ms=n.number("mass_kg", nonneg=True),
        source=path,
    )
    for r in (g, s, h, n, top):
        r.finish()
    return club


def load_subject(name_or_path: str | Path) -> Subject:
    """Read a robot or golfer file by name (``'H1'``) or path."""
    path = find_problem(name_or_path)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    top.expect_kind("a subject file")
    name = top.string("name")
    kind = top.string("kind", ("robot", "golfer"))
    club_ref = top.string("club")
    club_path = (path.parent / club_ref) if not Path(club_ref).is_absolute() else Path(club_ref)
    if not club_path.is_file():
        raise top.error("club", f"club file {club_path} does not exist")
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
