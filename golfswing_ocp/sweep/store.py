"""The results on disk: ``results.csv`` (one row per case, appended as tasks finish),
``sweep.json`` (which sweep and code wrote them) and ``sweep.lock``."""

from __future__ import annotations

import csv
import fcntl
import hashlib
import importlib.metadata
import io
import json
import os
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from ..errors import InputError
from .spec import Sweep

RESULTS, MANIFEST, LOCK = "results.csv", "sweep.json", "sweep.lock"


@lru_cache(maxsize=1)
def code_version() -> tuple[str, str]:
    """(package version, hash of what determines a row): the package's modules except the
    command line and the plots, and the CasADi and numpy versions (the compiled kernel is
    CasADi's C). A resume refuses rows written by another pair (:meth:`ResultStore.open`)."""
    try:
        version = importlib.metadata.version("golfswing_ocp")
    except importlib.metadata.PackageNotFoundError:
        version = "(not installed)"
    root = Path(__file__).resolve().parent.parent  # the package, not this folder
    h = hashlib.sha256(f"casadi {casadi.__version__}, numpy {np.__version__}".encode())
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        if rel.parts[0] not in ("cli", "plots"):  # they draw and print rows, they do not make them
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes())
    return version, h.hexdigest()[:16]


class ResultStore:
    """``results.csv`` (one row per case), ``sweep.json`` (which sweep and which code they
    belong to) and ``sweep.lock`` (held by the one run writing into the folder)."""

    def __init__(self, out: str | Path, sweep: Sweep):
        self.dir = Path(out)
        self.path, self.manifest, self.lock = self.dir / RESULTS, self.dir / MANIFEST, self.dir / LOCK
        self.sweep = sweep
        self.columns = ["case_id", *sweep.axis_names, "status", *sweep.outputs, "error", "warnings"]
        self.warnings: list[str] = []
        self._lock_fd: int | None = None

    def open(self) -> dict[int, dict[str, Any]]:
        """Create the directory or check that it holds this sweep; the rows already there.

        Takes the folder's lock until :meth:`close`: a second run into the same folder would
        run every case again and write each row twice, so it is refused while this one runs."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self._acquire()
        try:
            return self._open()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the folder's lock (the kernel releases it too when the process dies)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _acquire(self) -> None:
        fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise InputError(
                f"{self.dir}: another sweep is writing into it (process {holder} holds {self.lock}); "
                "two sweeps into one folder would run every case twice. Wait for it to finish "
                "(then rerun to resume), or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def _open(self) -> dict[int, dict[str, Any]]:
        fp = self.sweep.fingerprint()
        version, code = code_version()
        if self.manifest.exists():
            doc = json.loads(self.manifest.read_text(encoding="utf-8"))
            if (doc.get("version"), doc.get("code")) != (version, code):
                raise InputError(
                    f"{self.dir}: its rows were written by golfswing_ocp "
                    f"{doc.get('version', '(an older version)')} (code {doc.get('code', 'unrecorded')}), "
                    f"this is golfswing_ocp {version} (code {code}); a resume would mix rows of two "
                    f"versions. Start afresh: remove {self.dir} (or choose another --out) and rerun"
                )
            if doc.get("fingerprint") != fp:
                raise InputError(
                    f"{self.dir}: holds results of another sweep ('{doc.get('name')}', fingerprint "
                    f"{doc.get('fingerprint')}, this one {fp}); choose another --out or remove it"
                )
        elif self.path.exists():
            raise InputError(f"{self.path}: results without {MANIFEST}; choose another --out")
        else:
            doc = {"format": "golfswing-sweep/1", "name": self.sweep.name, "fingerprint": fp,
                   "version": version, "code": code, "cases": self.sweep.n_cases,
                   "columns": self.columns}  # fmt: skip
            self.manifest.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        if not self.path.exists():
            self._write(",".join(self.columns) + "\n")
        return {r["case_id"]: r for r in self.rows()}

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Append rows in one write, flushed to disk: a kill never leaves half a task."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        for r in rows:
            w.writerow([_fmt(r[c]) for c in self.columns])
        self._write(buf.getvalue())

    def _write(self, text: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, text.encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)

    def rows(self) -> list[dict[str, Any]]:
        """All rows, sorted by case id. A torn last line (a kill mid-write) is cut off, with a
        warning; its case is redone. Any other defect is an error naming the line."""
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            cut = raw.rfind(b"\n") + 1
            self.warnings.append(f"{self.path}: removed a torn last line (an interrupted write)")
            with self.path.open("r+b") as fh:
                fh.truncate(cut)
            raw = raw[:cut]
        lines = raw.decode("utf-8").splitlines()
        if not lines or lines[0] != ",".join(self.columns):
            raise InputError(f"{self.path}, line 1: header is not {','.join(self.columns)}")
        n_cases, out = self.sweep.n_cases, {}
        for lineno, fields in enumerate(csv.reader(lines[1:]), start=2):
            row = self._parse(fields, lineno)
            if not 0 <= row["case_id"] < n_cases:
                raise InputError(f"{self.path}, line {lineno}: case_id {row['case_id']} is not in the sweep")
            if row["case_id"] in out and out[row["case_id"]] != row:
                raise InputError(
                    f"{self.path}, line {lineno}: a second, different row for case {row['case_id']}"
                )
            out[row["case_id"]] = row
        return [out[k] for k in sorted(out)]

    def _parse(self, fields: list[str], lineno: int) -> dict[str, Any]:
        if len(fields) != len(self.columns):
            raise InputError(
                f"{self.path}, line {lineno}: {len(fields)} fields, expected {len(self.columns)}"
            )
        row: dict[str, Any] = {}
        for col, text in zip(self.columns, fields, strict=True):
            try:
                row[col] = _parse_value(col, text)
            except ValueError as exc:
                raise InputError(f"{self.path}, line {lineno}, column '{col}': {exc}") from exc
        if row["status"] not in ("ok", "failed"):
            raise InputError(f"{self.path}, line {lineno}, column 'status': {row['status']!r}")
        return row


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool | str):
        return str(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    return repr(float(v))  # round-trips exactly


def _parse_value(col: str, text: str) -> Any:
    if col == "case_id":
        return int(text)
    if col in ("status", "error", "warnings", "torque_profile"):
        return text
    return None if text == "" else float(text)

