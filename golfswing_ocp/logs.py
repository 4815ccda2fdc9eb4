"""Reading and writing swing and ring-down logs in the golfswing-log/1 format (SPEC section 6).

A log is a UTF-8 CSV file: ``# key: value`` metadata lines first, then one header line of exact
column names, then one row per sample with time strictly increasing. Validation is strict and
every defect has its own exception class (all :class:`LogError`, an
:class:`~golfswing_ocp.errors.InputError`), whose message names the file, the line and the
column or key. Nothing is dropped, clipped or guessed. Every kind of log goes through the same
row rules: in particular a last row without its end of line is refused as possibly torn, since
a write cut short can leave as many fields as the header. A UTF-8 byte-order mark is accepted;
a file larger than :data:`MAX_LOG_BYTES` is refused before it is read.

Units are SI and fixed per column (:data:`COLUMN_UNITS`). A log may declare a column's unit in
the metadata (``theta_unit: rad``); a declaration that differs from the SI unit is an error, and
so is a column name that carries a unit (``theta_deg``, ``theta [deg]``). The one exception is
the signal of a ring-down log (``tip_accel`` or ``strain``): its scale does not enter the
frequencies or damping ratios, so its declared unit is kept as free text.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = [
    "COLUMN_UNITS",
    "FORMAT",
    "Log",
    "LogColumnError",
    "LogDuplicateError",
    "LogEmptyError",
    "LogError",
    "LogHeaderError",
    "LogKeyError",
    "LogMetadataError",
    "LogNaNError",
    "LogNumberError",
    "LogRaggedRowError",
    "LogSampleRateError",
    "LogSizeError",
    "LogTimeOrderError",
    "LogTornRowError",
    "LogUnitError",
    "LogValueError",
    "ANGLE_QUANTISERS",
    "MAX_LOG_BYTES",
    "DRIVER_KEYS",
    "TAU1_SAMPLINGS",
    "format_log",
    "parse_log",
    "read_log",
    "write_log",
]

FORMAT = "golfswing-log/1"

#: The SI unit of every column the format knows, and the spellings accepted for it.
COLUMN_UNITS: dict[str, str] = {
    "t": "s",
    "theta": "rad",
    "beta": "rad",
    "tau1": "N m",
    "omega_ref": "rad/s",
    "Fn": "N",
    "TX": "N",
    "TY": "N",
    "tip_accel": "m/s^2",
    "strain": "1",
}
_UNIT_SPELLINGS = {
    "s": {"s"},
    "rad": {"rad"},
    "N m": {"n m", "nm", "n*m", "n.m", "n·m"},
    "rad/s": {"rad/s", "rad s^-1", "rad s-1"},
    "N": {"n"},
    "m/s^2": {"m/s^2", "m/s2", "m s^-2", "m s-2"},
    "1": {"1", "-", "m/m"},
}
SWING_COLUMNS = ("t", "theta", "beta", "tau1")
FORCE_COLUMNS = ("Fn", "TX", "TY")
RINGDOWN_SIGNALS = ("tip_accel", "strain")
REQUIRED_KEYS = ("format", "sample_rate_hz", "subject")
FORCE_KEYS = ("b_m", "ms_kg")
KINDS = ("swing", "ringdown")
#: What the ``tau1`` of a row means (metadata key ``tau1_sampling``; SPEC 6 leaves it open):
#: ``point``, the torque at the row's time (the default: a sampled profile); ``averaged``, the
#: mean torque over the sample period that ends at the row's time (a driver's averaged torque
#: monitor, and what the closed-loop C harness logs).
TAU1_SAMPLINGS = ("point", "averaged")
#: A closed loop's motor driver (optional metadata, all or none, with the ``omega_ref`` column and
#: ``tau1_sampling: averaged``): its PI velocity gains and loop rate. The driver's torque varies
#: inside each logged period (``kp`` times the arm's acceleration over it); with these keys the
#: swing fit models it there (:func:`golfswing_ocp.identify_engine.interval_graph`) instead of
#: holding the period's mean, which left c 2.7 sigma low on the C loop's own log.
DRIVER_KEYS = ("driver_kp_n_m_s_rad", "driver_ki_n_m_rad", "driver_rate_hz")
#: How a log's angle counters quantise (metadata key ``angle_quantiser``, SPEC 6): ``floor`` (a
#: counter, the count below), ``round`` (the nearest count) or ``unknown`` (the default: then the
#: zero offset of each angle channel is unknown, up to about a count, and a fit estimates it).
ANGLE_QUANTISERS = ("floor", "round", "unknown")
#: Relative tolerance of a time step against 1/sample_rate_hz: timestamps are written with
#: finite precision, so equality is too strict; a wrong rate is off by far more than this.
_RATE_TOLERANCE = 1e-3
#: The largest log :func:`read_log` reads. A 1 kHz swing log is ~40 kB per second of swing; the
#: real ring-down recordings (20 s at ~5.6 kHz) have 2.2 MB, and `golfswing ringdown` needs
#: about 80 times a log's size in memory (174 MB for one; a 50 MB log took 4.3 GB). 16 MB, 7
#: times the real recordings, keeps a fit within ~1.3 GB; a larger file is refused unread.
MAX_LOG_BYTES = 16_000_000
_BOM = "\ufeff"


def _unit_stripped(name: str) -> str | None:
    """The known column a name denotes with a unit attached (``theta [deg]``, ``theta_deg``)."""
    for base in (re.split(r"[\[(]", name, maxsplit=1)[0].strip(), name.rsplit("_", 1)[0]):
        if base != name and base in COLUMN_UNITS:
            return base
    return None


# --------------------------------------------------------------------------------------------
# Errors: one class per defect
# --------------------------------------------------------------------------------------------
class LogError(InputError):
    """A log file is defective. The message names the file, the line and the column or key."""

    def __init__(
        self,
        path: Path | str | None,
        message: str,
        *,
        line: int | None = None,
        column: str | None = None,
        key: str | None = None,
    ):
        self.path = None if path is None else Path(path)
        self.line, self.column, self.key = line, column, key
        parts = [str(self.path) if self.path is not None else "<log>"]
        if line is not None:
            parts.append(f"line {line}")
        if column is not None:
            parts.append(f"column '{column}'")
        if key is not None:
            parts.append(f"key '{key}'")
        super().__init__(f"{', '.join(parts)}: {message}")


class LogHeaderError(LogError):
    """The format line or the header line of column names is missing or malformed."""


class LogMetadataError(LogError):
    """A metadata line is not of the form ``# key: value``."""


class LogDuplicateError(LogError):
    """A metadata key or a column name appears twice."""


class LogKeyError(LogError):
    """A required metadata key is missing."""


class LogValueError(LogError):
    """A metadata value is not what its key needs (a number, a known kind, a positive value)."""


class LogColumnError(LogError):
    """A required column is missing, or a column name is not one the format knows."""


class LogUnitError(LogError):
    """A column is declared (or named) in a unit other than its SI unit."""


class LogNumberError(LogError):
    """A field of a data row is not a number."""


class LogNaNError(LogError):
    """A field is NaN or infinite."""


class LogRaggedRowError(LogError):
    """A data row has more or fewer fields than the header."""


class LogTornRowError(LogRaggedRowError):
    """The last data row has no end of line: a write cut short (it may have lost digits or fields)."""


class LogSizeError(LogError):
    """The file is larger than any log a user means (:data:`MAX_LOG_BYTES`)."""


class LogTimeOrderError(LogError):
    """Time is not strictly increasing."""


class LogSampleRateError(LogError):
    """The time steps do not fit the declared ``sample_rate_hz``."""


class LogEmptyError(LogError):
    """The log has a header but no data rows."""


# --------------------------------------------------------------------------------------------
# The log
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Log:
    """A validated log: metadata (strings, with their line numbers) and columns (float arrays).

    Attributes
    ----------
    path : the file it came from (None for a log built in memory).
    kind : ``'swing'`` or ``'ringdown'``.
    meta : every metadata key as written (values are stripped strings).
    meta_lines : the 1-based line of each metadata key, for error messages downstream.
    columns : column name -> values, in file order.
    sample_rate_hz : the declared rate, or None for ``nonuniform`` (ring-down logs only).
    """

    path: Path | None
    kind: str
    meta: dict[str, str]
    meta_lines: dict[str, int]
    columns: dict[str, np.ndarray]
    sample_rate_hz: float | None
    header_line: int = 0
    units: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise LogColumnError(
                self.path, f"the log has no column '{name}'", column=name, line=self.header_line
            )
        return self.columns[name]

    def has(self, name: str) -> bool:
        """Whether the log has column ``name``."""
        return name in self.columns

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.columns["t"].size)

    @property
    def subject(self) -> str:
        return self.meta["subject"]

    @property
    def tau1_sampling(self) -> str:
        """``'point'`` or ``'averaged'``: what a row's ``tau1`` means (see :data:`TAU1_SAMPLINGS`)."""
        return self.meta.get("tau1_sampling", "point")

    @property
    def angle_quantiser(self) -> str:
        """``'floor'``, ``'round'`` or ``'unknown'``: how the angles were quantised (see
        :data:`ANGLE_QUANTISERS`); only a stated quantiser fixes the angles' zero offsets."""
        return self.meta.get("angle_quantiser", "unknown")

    def error(self, cls: type[LogError], key: str, message: str) -> LogError:
        """An error of class ``cls`` that points at metadata ``key`` of this log."""
        return cls(self.path, message, line=self.meta_lines.get(key), key=key)

    def meta_float(self, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
        """A metadata value as a finite float, or a :class:`LogKeyError`/:class:`LogValueError`."""
        if key not in self.meta:
            raise LogKeyError(self.path, "missing metadata key", key=key)
        return _as_float(self.meta[key], self.path, self.meta_lines.get(key), key, positive, nonneg)

    def meta_float_or_none(self, key: str, *, positive: bool = False) -> float | None:
        """Like :meth:`meta_float` for an optional key: None when absent."""
        return self.meta_float(key, positive=positive) if key in self.meta else None


def _as_float(
    text: str, path: Path | None, line: int | None, key: str, positive: bool = False, nonneg: bool = False
) -> float:
    try:
        v = float(text)
    except ValueError:
        raise LogValueError(path, f"must be a number, got {text!r}", line=line, key=key) from None
    if not math.isfinite(v):
        raise LogValueError(path, f"must be finite, got {text!r}", line=line, key=key)
    if positive and v <= 0:
        raise LogValueError(path, f"must be positive, got {v}", line=line, key=key)
    if nonneg and v < 0:
        raise LogValueError(path, f"must be non-negative, got {v}", line=line, key=key)
    return v


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
def _parse_metadata(lines: list[str], path: Path | None) -> tuple[dict[str, str], dict[str, int], int]:
    """Metadata lines at the top; returns (meta, meta_lines, index of the header line)."""
    meta: dict[str, str] = {}
    where: dict[str, int] = {}
    i = 0
    while i < len(lines) and lines[i].lstrip().startswith("#"):
        body = lines[i].lstrip()[1:].strip()
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*)", body)
        if m is None:
            raise LogMetadataError(
                path, f"metadata must read '# key: value', got {lines[i].strip()!r}", line=i + 1
            )
        key, value = m.group(1), m.group(2).strip()
        if key in meta:
            raise LogDuplicateError(
                path, f"metadata key repeated (first on line {where[key]})", line=i + 1, key=key
            )
        meta[key], where[key] = value, i + 1
        i += 1
    if "format" not in meta:
        raise LogHeaderError(
            path, f"not a golfswing log: the first lines must include '# format: {FORMAT}'", line=1
        )
    if meta["format"] != FORMAT:
        raise LogHeaderError(
            path, f"unsupported format {meta['format']!r}; this reader knows {FORMAT!r}",
            line=where["format"], key="format",
        )  # fmt: skip
    return meta, where, i


def _check_keys(meta: dict[str, str], where: dict[str, int], path: Path | None) -> tuple[str, float | None]:
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise LogKeyError(path, "missing required metadata key", key=key)
    for key, default, choices in (
        ("kind", "swing", KINDS),
        ("tau1_sampling", "point", TAU1_SAMPLINGS),
        ("angle_quantiser", "unknown", ANGLE_QUANTISERS),
    ):
        value = meta.get(key, default)
        if value not in choices:
            raise LogValueError(
                path, f"{key} must be one of {list(choices)}, got {value!r}", line=where[key], key=key
            )
    kind = meta.get("kind", "swing")
    rate_text = meta["sample_rate_hz"]
    if rate_text == "nonuniform":
        if kind != "ringdown":
            raise LogValueError(
                path, "'nonuniform' sampling is allowed only for kind: ringdown; a swing log is 1 kHz",
                line=where["sample_rate_hz"], key="sample_rate_hz",
            )  # fmt: skip
        return kind, None
    return kind, _as_float(rate_text, path, where["sample_rate_hz"], "sample_rate_hz", positive=True)


def _parse_header(line: str, lineno: int, path: Path | None, kind: str) -> list[str]:
    if not line.strip():
        raise LogHeaderError(
            path, "expected the header line of column names, found an empty line", line=lineno
        )
    names = [n.strip() for n in line.split(",")]
    for name in names:
        if name in COLUMN_UNITS:
            continue
        base = _unit_stripped(name)
        if base is not None:
            raise LogUnitError(
                path, f"column names are exact and units SI: use '{base}' in "
                f"{COLUMN_UNITS[base]}, not {name!r}", line=lineno, column=name,
            )  # fmt: skip
        if not name:
            raise LogHeaderError(path, "empty column name in the header", line=lineno)
        raise LogColumnError(
            path, f"unknown column; the format knows {list(COLUMN_UNITS)}", line=lineno, column=name
        )
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise LogDuplicateError(path, "column appears twice in the header", line=lineno, column=name)
        seen.add(name)
    required = SWING_COLUMNS if kind == "swing" else ("t",)
    for name in required:
        if name not in names:
            raise LogColumnError(
                path,
                f"missing required column (a {kind} log needs {list(required)})",
                line=lineno,
                column=name,
            )
    if kind == "ringdown" and not any(s in names for s in RINGDOWN_SIGNALS):
        raise LogColumnError(
            path,
            f"a ringdown log needs one of {list(RINGDOWN_SIGNALS)}",
            line=lineno,
            column=RINGDOWN_SIGNALS[0],
        )
    return names


def _check_units(
    meta: dict[str, str], where: dict[str, int], names: list[str], kind: str, path: Path | None
) -> dict[str, str]:
    units: dict[str, str] = {}
    for key, value in meta.items():
        if not key.endswith("_unit"):
            continue
        col = key[: -len("_unit")]
        if col not in COLUMN_UNITS:
            raise LogUnitError(
                path, f"declares the unit of an unknown column '{col}'", line=where[key], key=key
            )
        if col not in names:
            raise LogUnitError(
                path,
                f"declares the unit of column '{col}', which the log does not have",
                line=where[key],
                key=key,
            )
        if kind == "ringdown" and col in RINGDOWN_SIGNALS:
            units[col] = value  # scale-free for frequencies and damping ratios
            continue
        si = COLUMN_UNITS[col]
        if value.strip().lower() not in _UNIT_SPELLINGS[si]:
            raise LogUnitError(
                path, f"column '{col}' must be in {si} (SI), the log says {value!r}", line=where[key], key=key
            )
        units[col] = si
    return units


def _parse_rows(
    lines: list[str], start: int, names: list[str], path: Path | None, terminated: bool
) -> dict[str, np.ndarray]:
    """The data rows, every kind of log by the same rules; ``terminated``: the text ends a line."""
    ncol = len(names)
    end = len(lines)
    while end > start and not lines[end - 1].strip():
        end -= 1  # trailing blank lines are the end of the file, not missing rows
    if end == start:
        raise LogEmptyError(path, "the log has a header but no data rows", line=start)
    if end == len(lines) and not terminated:
        # a row is complete only with its end of line (format_log writes one): without it,
        # "2.0,1.8" may be what is left of "2.0,1.8738...", and the field count cannot tell
        fields = lines[end - 1].split(",")
        raise LogTornRowError(
            path, "the last row has no end of line, so it may be cut short (a torn write); "
            "remove it, or end it with a newline if it is complete",
            line=end, column=names[min(len(fields), ncol) - 1],
        )  # fmt: skip
    data = np.empty((end - start, ncol))
    for r in range(start, end):
        fields = lines[r].split(",")
        if len(fields) != ncol:
            raise LogRaggedRowError(
                path, f"row has {len(fields)} fields, the header has {ncol}", line=r + 1,
                column=names[min(len(fields), ncol) - 1] if fields else None,
            )  # fmt: skip
        for c, text in enumerate(fields):
            try:
                v = float(text)
            except ValueError:
                raise LogNumberError(
                    path, f"not a number: {text.strip()!r}", line=r + 1, column=names[c]
                ) from None
            if not math.isfinite(v):
                raise LogNaNError(
                    path, f"{text.strip()!r} is not a finite number", line=r + 1, column=names[c]
                )
            data[r - start, c] = v
    return {name: data[:, c].copy() for c, name in enumerate(names)}


def _check_time(t: np.ndarray, first_line: int, rate: float | None, path: Path | None) -> None:
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise LogTimeOrderError(
            path,
            f"time is not strictly increasing: t = {t[k]!r} after {t[k - 1]!r}",
            line=first_line + k,
            column="t",
        )
    if rate is None or dt.size == 0:
        return
    step = 1.0 / rate
    off = np.flatnonzero(np.abs(dt - step) > _RATE_TOLERANCE * step)
    if off.size:
        k = int(off[0]) + 1
        raise LogSampleRateError(
            path, f"time step {dt[k - 1]:.6g} s does not fit sample_rate_hz = {rate:g} (step {step:.6g} s)",
            line=first_line + k, column="t",
        )  # fmt: skip


def _check_force_keys(
    log_meta: dict[str, str], where: dict[str, int], names: list[str], path: Path | None
) -> None:
    if not any(c in names for c in FORCE_COLUMNS):
        return
    for key in FORCE_KEYS:
        if key not in log_meta:
            raise LogKeyError(
                path, f"a log with force columns needs the metadata key (needs {list(FORCE_KEYS)})", key=key
            )
        _as_float(log_meta[key], path, where[key], key, nonneg=True)


def read_log(path: str | Path, *, max_bytes: int = MAX_LOG_BYTES) -> Log:
    """Read and validate a golfswing-log/1 file (UTF-8; a byte-order mark is allowed).

    Files larger than ``max_bytes`` are refused before they are read.

    Parameters
    ----------
    path : str or Path
        The log's path (a shipped log's name goes through
        :func:`~golfswing_ocp.shipped.find_log` first).
    max_bytes : int, optional
        The largest file read (:data:`MAX_LOG_BYTES`).

    Returns
    -------
    Log
        Its columns (SI units, by name), metadata, units and sample rate, validated against
        SPEC 6.

    Raises
    ------
    LogError
        One of its subclasses, naming the file, the line and the column or key.

    Examples
    --------
    >>> from golfswing_ocp import find_log, read_log
    >>> log = read_log(find_log("swing_R_noisy"))
    >>> log.sample_rate_hz, log.meta["subject"], "tau1" in log.columns
    (1000.0, 'R', True)
    """
    path = Path(path)
    if path.is_dir():
        raise LogError(path, "is a directory, not a log (give a .csv file in it)")
    if path.exists() and not path.is_file():  # /dev/zero or a pipe would be read for ever
        raise LogError(path, "is not a regular file (a device, pipe or socket), so not a log")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise LogSizeError(
                path, f"the file has {size:,} bytes, more than the {max_bytes:,} a log may have "
                "(MAX_LOG_BYTES, 7 times a 20 s ring-down at 5.6 kHz); cut or decimate the log, "
                "or raise the bound with read_log(path, max_bytes=N)",
            )  # fmt: skip
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LogError(path, f"cannot read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise LogError(path, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    return parse_log(text, path)


def parse_log(text: str, path: Path | None = None) -> Log:
    """Validate log text (see :func:`read_log`); ``path`` is used in messages only."""
    text = text.removeprefix(_BOM)  # editors on Windows write UTF-8 with a byte-order mark
    lines = text.splitlines()
    meta, where, header_idx = _parse_metadata(lines, path)
    kind, rate = _check_keys(meta, where, path)
    if header_idx >= len(lines):
        raise LogHeaderError(path, "no header line of column names after the metadata", line=header_idx + 1)
    names = _parse_header(lines[header_idx], header_idx + 1, path, kind)
    units = _check_units(meta, where, names, kind, path)
    for k in names:
        units.setdefault(k, COLUMN_UNITS[k])
    if kind == "swing":
        _check_force_keys(meta, where, names, path)
    columns = _parse_rows(lines, header_idx + 1, names, path, text.endswith(("\n", "\r")))
    _check_time(columns["t"], header_idx + 2, rate, path)
    return Log(path, kind, meta, where, columns, rate, header_line=header_idx + 1, units=units)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
def format_log(columns: dict[str, np.ndarray], meta: dict[str, object]) -> str:
    """The text of a log (see :func:`write_log`)."""
    meta = dict(meta)
    if "format" in meta and meta["format"] != FORMAT:
        raise ValueError(f"format must be {FORMAT!r}, got {meta['format']!r}")
    meta.pop("format", None)
    out = [f"# format: {FORMAT}"]
    for key, value in meta.items():
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise ValueError(f"metadata key {key!r} is not an identifier")
        text = repr(value) if isinstance(value, float) else str(value)
        if "\n" in text:
            raise ValueError(f"metadata value of {key!r} spans lines")
        out.append(f"# {key}: {text}")
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float) for n in names]
    n = {a.size for a in arrays}
    if len(n) != 1:
        raise ValueError(
            f"columns differ in length: { {k: a.size for k, a in zip(names, arrays, strict=True)} }"
        )
    out.append(",".join(names))
    stacked = np.column_stack(arrays)
    # repr is the shortest text that round-trips the double (noise-free tests rely on it)
    out.extend(",".join(map(repr, row)) for row in stacked.tolist())
    return "\n".join(out) + "\n"


def write_log(path: str | Path, columns: dict[str, np.ndarray], meta: dict[str, object]) -> Log:
    """Write a log and read it back, so that nothing invalid is ever written.

    Parameters
    ----------
    path : target file.
    columns : column name -> values (names from :data:`COLUMN_UNITS`; ``t`` first is usual).
    meta : metadata; ``format`` is added. Needs ``sample_rate_hz`` and ``subject``.

    Returns
    -------
    The log as :func:`read_log` sees it.
    """
    path = Path(path)
    text = format_log(columns, meta)
    log = parse_log(text, path)  # refuse to write what we would refuse to read
    path.write_text(text, encoding="utf-8")
    return log
