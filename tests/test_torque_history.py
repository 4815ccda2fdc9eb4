"""Edges of ``read_torque_history`` that the replay tests (test_replay.py) do not reach."""

from __future__ import annotations

from pathlib import Path

import pytest

from golfswing_ocp.torque_history import TorqueHistoryError, read_torque_history


def test_an_unreadable_file_is_an_error_naming_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "torque.csv"
    path.write_text("t,tau1\n0,1\n0.3,1\n", encoding="utf-8")

    def denied(self: Path, *args: object, **kwargs: object) -> str:
        raise PermissionError(13, "Permission denied", str(self))

    # chmod cannot make a file unreadable to root (CI may run as root): the OS's refusal is faked
    monkeypatch.setattr(Path, "read_text", denied)
    with pytest.raises(TorqueHistoryError, match=r"torque\.csv.*cannot read: Permission denied"):
        read_torque_history(path)


def test_a_readable_table_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "torque.csv"
    path.write_text("t,tau1\n0,1\n0.3,2\n", encoding="utf-8")
    history = read_torque_history(path)
    assert history.shoulder(0.15) == pytest.approx(1.5, abs=1e-12)  # linear in between
