"""Issue 18 item 23: every speed figure comes with its CPU, its ISA, the load and the numpy gauge of
the same run, its ratio to that gauge, and goals in seconds judged scaled to the reference gauge.

No timed assertions: the benchmarks' own timings are replaced by fixed values where a test runs
their bookkeeping, and the scripts are only asked for --help.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from golfswing_ocp import benchmark
from golfswing_ocp.benchmark import (
    RATIO_CONVENTION,
    REFERENCE_GAUGE_S,
    cpu_isa,
    cpu_name,
    format_machine,
    goal_verdict,
    machine_info,
)

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
#: the scripts that time something and so print the machine header; each offers --json
TIMING_SCRIPTS = ["bench_ocp", "bench_sweep", "bench_identify", "bench_impedance", "bench_codegen",
                  "bench_cli", "bench_shaft_modes"]  # fmt: skip
FIXED_GAUGE_S = 1.8  # a machine half as fast as the reference one (REFERENCE_GAUGE_S = 0.9)


def _script(name: str) -> ModuleType:
    """A benchmark script imported as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cpu_name_and_isa_are_strings():
    assert isinstance(cpu_name(), str) and cpu_name().strip()
    assert cpu_isa() in ("AVX-512", "AVX2", "other")


def test_cpu_name_without_proc_cpuinfo_asks_lscpu(monkeypatch):
    """Where /proc/cpuinfo cannot be read (or has no model name) lscpu names the CPU."""

    def no_file(*a, **k):
        raise OSError("no /proc/cpuinfo")

    class Done:
        stdout = "Architecture: aarch64\nModel name:   Neoverse-N1\n"

    monkeypatch.setattr("builtins.open", no_file)
    monkeypatch.setattr(benchmark.subprocess, "run", lambda *a, **k: Done())
    assert cpu_name() == "Neoverse-N1"


@pytest.mark.parametrize(
    ("raw_s", "goal_s", "gauge_s", "normalised_s", "met"),
    [
        (0.40, 0.25, 1.8, 0.20, True),  # slow machine: 0.4 s here is 0.2 s on the reference one
        (0.20, 0.25, 0.45, 0.40, False),  # fast machine: 0.2 s here is 0.4 s there
        (0.25, 0.25, REFERENCE_GAUGE_S, 0.25, True),  # the reference machine itself
    ],
)
def test_goal_is_judged_scaled_to_the_reference_gauge(raw_s, goal_s, gauge_s, normalised_s, met):
    v = goal_verdict(raw_s, goal_s, gauge_s)
    assert v["raw_s"] == raw_s
    assert v["normalised_s"] == pytest.approx(normalised_s, rel=1e-12)
    assert v["ratio_to_gauge"] == pytest.approx(gauge_s / raw_s, rel=1e-12)
    assert v["met"] is met


def test_machine_info_has_the_header_keys():
    m = machine_info(FIXED_GAUGE_S)  # a given gauge: nothing is timed
    assert m["cpu"] == cpu_name() and m["isa"] == cpu_isa()
    assert len(m["loadavg"]) == 3 and m["numpy_gauge_s"] == FIXED_GAUGE_S
    assert m["reference_gauge_s"] == REFERENCE_GAUGE_S and m["ratio"] == RATIO_CONVENTION
    line = format_machine(m)
    for part in (m["cpu"], m["isa"], "1.800 s", "numpy loop / this", "2-3x"):
        assert part in line
    json.dumps(m)  # goes into every --json document as is


def test_golfswing_bench_json_has_cpu_and_isa(monkeypatch):
    """The timings are replaced by fixed values: what is tested is the report's keys."""
    monkeypatch.setattr(benchmark, "_numpy_rk4_ms", lambda *a: 700.0)
    monkeypatch.setattr(benchmark, "_medians_ms", lambda fn, repeats: (2.0, 2.0))
    monkeypatch.setattr(benchmark, "_median_ms", lambda fn, repeats: 100.0)
    monkeypatch.setattr(benchmark, "_casadi_wall_ms", lambda *a: 1.0)
    monkeypatch.setattr(benchmark, "_kernel_ms", lambda *a: 0.5)
    r = benchmark.run_benchmark(1)
    assert r["cpu"] == cpu_name() and r["isa"] == cpu_isa()
    assert r["ratio_numpy_loop_over_vm"] == pytest.approx(350.0, rel=1e-12)
    # 2 ms with a 700 ms gauge is 2 * 900 / 700 ms on the reference machine
    vm, compiled = r["goal_swing_vm"], r["goal_swing_compiled"]  # goals 5 ms and 0.5 ms (issue 13)
    assert vm["normalised_s"] == pytest.approx(2e-3 * REFERENCE_GAUGE_S / 0.7, rel=1e-12)
    assert vm["met"] and (compiled is None or not compiled["met"])  # None: no C compiler
    text = benchmark.format_report(r)
    assert cpu_isa() in text
    goal_lines = [line for line in text.splitlines() if "goal:" in line]
    assert "vm swing <= 5 ms" in goal_lines[0] and "): met (2.000 ms raw, 2.571 ms scaled)" in goal_lines[0]
    assert compiled is None or ("compiled swing <= 0.5 ms" in goal_lines[1] and "NOT met" in goal_lines[1])


@pytest.mark.parametrize("name", [*TIMING_SCRIPTS, "run_all"])
def test_benchmark_script_help(name):
    res = subprocess.run([sys.executable, str(BENCH / f"{name}.py"), "--help"], capture_output=True,
                         text=True, timeout=60, check=False)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert ("--json" in res.stdout) is (name != "run_all")


def test_bench_cli_reports_ratios_and_scaled_goals():
    """bench_cli's figures (4 fresh interpreters, once each) beside a fixed gauge."""
    m = machine_info(FIXED_GAUGE_S)
    r = _script("bench_cli").run(1, m)
    assert r["machine"] is m
    for case in ("help", "simulate_help", "usage_error", "python_start"):
        assert r[f"{case}_ratio_numpy_loop_over_wall"] == pytest.approx(FIXED_GAUGE_S / r[f"{case}_wall_s"])
    v = r["help_goal"]
    assert v["normalised_s"] == pytest.approx(v["raw_s"] * REFERENCE_GAUGE_S / FIXED_GAUGE_S)


def test_run_all_writes_one_report_and_keeps_an_existing_one(tmp_path, monkeypatch, capsys):
    run_all = _script("run_all")
    monkeypatch.setattr(run_all, "COMMANDS", {
        "one": [sys.executable, "-c", "print('goal: <= 1 s: met (0.5 s)')"],
        "two": [sys.executable, "-c", "print('goal: <= 1 s: NOT met (2 s)')"],
    })  # fmt: skip
    report = tmp_path / "speed.txt"
    monkeypatch.setattr(sys, "argv", ["run_all.py", str(report)])
    assert run_all.main() == 0
    text = report.read_text(encoding="utf-8")
    assert cpu_name() in text and cpu_isa() in text and "numpy loop / this" in text
    assert "== one:" in text and "== two:" in text and "(exit 0," in text
    summary = text.split("the goals' verdicts above, together")[1]
    assert "one: goal: <= 1 s: met" in summary and "two: goal: <= 1 s: NOT met" in summary
    # a second run does not replace it without --force
    report.write_text("the user's notes", encoding="utf-8")
    with pytest.raises(SystemExit) as exc:
        run_all.main()
    assert exc.value.code == 2
    assert "--force" in capsys.readouterr().err
    assert report.read_text(encoding="utf-8") == "the user's notes"
    monkeypatch.setattr(sys, "argv", ["run_all.py", str(report), "--force", "--only", "one"])
    assert run_all.main() == 0
    text = report.read_text(encoding="utf-8")
    assert "== one:" in text and "== two:" not in text
