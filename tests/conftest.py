"""Helpers shared by the tests of the command line's edges.

Bad input must end in one message on stderr and exit code 2, never a traceback, and no command
may write outside the output directory it was given. These helpers run the real console entry
point in a subprocess and take snapshots of directory trees, so that each edge test can assert
all three.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# identify_swing's default backend, "auto", compiles each new fit graph once (a minute or more
# each, cached): the suite fits dozens of graphs on a cold cache, so it fits on the VM unless the
# environment says otherwise; tests/test_identify_backend.py tests "auto" itself, and the
# compiled backend's tests ask for it by name
os.environ.setdefault("GOLFSWING_IDENTIFY_BACKEND", "vm")


def run_cli(*args: str, cwd: Path | str | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m golfswing_ocp.cli ARGS`` (this checkout's package) and capture its output."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH", "")]))
    return subprocess.run(
        [sys.executable, "-m", "golfswing_ocp.cli", *map(str, args)],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def edited_copy(src: Path, dest: Path, *edits: tuple[str, str]) -> Path:
    """``src``'s text with textual edits ``(old, new)`` (each must apply, once) written to ``dest``."""
    text = Path(src).read_text()
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    dest.write_text(text)
    return dest


def snapshot(root: Path | str) -> dict[str, str]:
    """Relative path -> sha256 of every file below ``root`` (a missing root is an empty tree)."""
    root = Path(root)
    if not root.exists():
        return {}
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def changed(before: dict[str, str], after: dict[str, str], *, allowed: str | None = None) -> list[str]:
    """Files added, removed or modified between two snapshots, except those under ``allowed``."""
    keys = set(before) | set(after)
    out = sorted(k for k in keys if before.get(k) != after.get(k))
    if allowed is not None:
        prefix = allowed.rstrip("/") + "/"
        out = [k for k in out if not (k == allowed or k.startswith(prefix))]
    return out


def assert_clean_failure(
    proc: subprocess.CompletedProcess, *, code: int = 2, match: str | None = None
) -> str:
    """Exit ``code``, no traceback, a non-empty message on stderr (containing ``match``); returns it."""
    err = proc.stderr
    assert proc.returncode == code, (
        f"exit {proc.returncode}, expected {code}\nstdout: {proc.stdout}\nstderr: {err}"
    )
    assert "Traceback" not in err, err
    assert err.strip(), "no message on stderr"
    if match is not None:
        assert match in err, err
    return err


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A fresh, empty current directory for a command (so a stray default path shows up here)."""
    d = tmp_path / "cwd"
    d.mkdir()
    monkeypatch.chdir(d)
    return d
