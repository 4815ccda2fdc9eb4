"""identify_swing's backend choice: ``auto`` compiles where a compiler is found and the build is
short, the VM otherwise; the environment variable sets what ``auto`` means."""

from __future__ import annotations

import pytest

from golfswing_ocp import identify_engine as engine
from golfswing_ocp.errors import InputError


@pytest.fixture()
def graph():
    return engine.interval_graph(("c", "d1"), 2, None).interval


def test_auto_compiles_a_small_graph_where_a_compiler_is_found(monkeypatch, graph):
    monkeypatch.delenv(engine.BACKEND_ENV, raising=False)
    monkeypatch.setattr(engine, "find_compiler", lambda: "/usr/bin/cc")
    assert engine.resolve_backend("auto", graph) == "compiled"
    assert engine.resolve_backend("vm", graph) == "vm"  # a backend asked for by name is kept


def test_auto_fits_on_the_vm_without_a_compiler_and_says_why(monkeypatch, capsys, graph):
    monkeypatch.delenv(engine.BACKEND_ENV, raising=False)
    monkeypatch.setattr(engine, "find_compiler", lambda: None)
    engine.say_once.cache_clear()
    assert engine.resolve_backend("auto", graph) == "vm"
    assert "no C compiler" in capsys.readouterr().err


def test_auto_keeps_a_graph_whose_build_takes_too_long_on_the_vm(monkeypatch, capsys, graph):
    """The estimate is cbuild's, from the graph's size: the drag club's interval (~950,000
    operations) is estimated at about 5 min and stays on the VM; a limit below this small
    graph's estimate does the same to it."""
    monkeypatch.delenv(engine.BACKEND_ENV, raising=False)
    monkeypatch.setattr(engine, "find_compiler", lambda: "/usr/bin/cc")
    build_s = engine.estimate_s(int(engine.C_BYTES_PER_INSTRUCTION * graph.n_instructions()), engine.CFLAGS)
    assert 0 < build_s < engine.AUTO_BUILD_MAX_S
    monkeypatch.setattr(engine, "AUTO_BUILD_MAX_S", 0.5 * build_s)
    engine.say_once.cache_clear()
    assert engine.resolve_backend("auto", graph) == "vm"
    assert "--backend compiled builds it once" in capsys.readouterr().err


def test_the_environment_sets_what_auto_means(monkeypatch, graph):
    monkeypatch.setattr(engine, "find_compiler", lambda: None)
    monkeypatch.setenv(engine.BACKEND_ENV, "compiled")
    assert engine.resolve_backend("auto", graph) == "compiled"
    monkeypatch.setenv(engine.BACKEND_ENV, "fast")
    with pytest.raises(InputError, match=engine.BACKEND_ENV):
        engine.resolve_backend("auto", graph)
    with pytest.raises(ValueError, match="backend must be one of"):
        engine.resolve_backend("gpu", graph)


def test_the_fit_reports_the_backend_that_ran(monkeypatch):
    from golfswing_ocp.identify import identify_swing, load_identify_settings
    from golfswing_ocp.logs import read_log
    from golfswing_ocp.shipped import find_log

    monkeypatch.setenv(engine.BACKEND_ENV, "vm")
    fit = identify_swing(read_log(find_log("swing_R_noisy")), load_identify_settings())
    assert fit.meta["backend"] == "vm"
