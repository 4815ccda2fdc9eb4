"""The layout object the model owns (issue 19): its sizes and indices agree with the graph's
own names and shapes, for every variant the model supports."""

import ast
import itertools
from pathlib import Path

import numpy as np
import pytest

import golfswing_ocp
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import (
    MASS_MARGIN_MIN,
    PAPER_LAYOUT,
    Layout,
    build_model,
    check_layout,
    check_state,
    layout_for,
    layout_of,
)
from golfswing_ocp.params import MAX_MODES, load_subject


@pytest.mark.parametrize(("n", "stiff"), list(itertools.product(range(1, MAX_MODES + 1), (False, True))))
def test_layout_indices_name_the_states_they_index(n, stiff):
    lay = Layout(n, stiff)
    names = lay.state_names
    assert len(names) == lay.nx == 2 * lay.nq
    assert names[lay.theta] == "theta" and names[lay.beta] == "beta"
    assert [names[i] for i in lay.q] == [f"q{i}" for i in range(1, n + 1)]
    assert names[lay.theta_dot] == "theta_dot" and names[lay.beta_dot] == "beta_dot"
    assert [names[i] for i in lay.q_dot] == [f"q{i}_dot" for i in range(1, n + 1)]
    assert [names[i] for i in lay.locked] == ["beta", "beta_dot"]
    assert lay.param_names[lay.param_index("EI")] == "EI"
    assert Layout.of(np.zeros(lay.n_params)) == lay  # a parameter vector tells its layout
    assert layout_of(np.zeros(lay.n_params)) == (n, stiff)


@pytest.mark.parametrize(("n", "stiff"), [(2, False), (3, True), (1, False)])
def test_the_models_layout_is_the_shape_of_its_graph(n, stiff):
    model = build_model(n_modes=n, stiffening=stiff)
    lay = model.layout
    assert (lay.n_modes, lay.stiffening) == (n, stiff)
    assert model.f.size1_in(0) == lay.nx and model.f.size1_out(0) == lay.nx
    assert model.f.size1_in(2) == lay.n_params
    assert MASS_MARGIN_MIN > 0


def test_the_paper_layout_is_spec_1s():
    assert PAPER_LAYOUT == Layout(2, False)
    assert PAPER_LAYOUT.describe() == "8 states (2 modes, not stiffened)"
    with pytest.raises(ValueError, match="1 to"):
        Layout(MAX_MODES + 1)
    with pytest.raises(KeyError, match="no parameter 'sa11'"):
        PAPER_LAYOUT.param_index("sa11")


# --------------------------------------------------------------------------------------------
# One layout, read from the model (issue 19 section 1)
# --------------------------------------------------------------------------------------------
PACKAGE = Path(golfswing_ocp.__file__).parent
#: the paper layout's names, which only model.py (their owner) may use as sizes or indices
PAPER_CONSTANTS = {"NX", "PARAM_NAMES", "STATE_NAMES"}
#: modules that still read the paper's layout from the constants, with the reason
ALLOWED = {
    "ocp/": "issue 19 OCP branch: the OCP package is generalised there",
}


def _paper_constant_uses(path: Path) -> list[str]:
    """``name:line`` of every use of a paper-layout constant in a module (names and attributes)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        name = None
        if isinstance(node, ast.Name):
            name = node.id
        elif isinstance(node, ast.Attribute):
            name = node.attr
        elif isinstance(node, ast.alias):
            name = node.name
        if name in PAPER_CONSTANTS:
            found.append(f"{name}:{getattr(node, 'lineno', '?')}")
    return found


def test_no_module_below_the_model_sizes_itself_by_the_paper_layout():
    offenders = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel == "model.py" or any(rel.startswith(prefix) for prefix in ALLOWED):
            continue
        uses = _paper_constant_uses(path)
        if uses:
            offenders[rel] = uses
    assert not offenders, f"read sizes and indices from model.layout / Layout.of(p), not: {offenders}"


def test_the_allow_list_still_allows_something():
    """An allow-list entry whose modules no longer use the constants must go (issue 19 OCP branch)."""
    for prefix in ALLOWED:
        assert any(_paper_constant_uses(p) for p in (PACKAGE / prefix).rglob("*.py")), prefix


@pytest.mark.parametrize(
    ("got", "words"),
    [
        (Layout(3, True), "of layout 10 states (3 modes, stiffened), expected 8 states (2 modes, not stiff"),
        (np.zeros(Layout(2, True).n_params), "is of layout 8 states (2 modes, stiffened), expected 8 states"),
        (np.zeros(5), "has 5 entries, which is no model layout's parameter vector; expected 8 states"),
    ],
)
def test_check_layout_names_both_layouts(got, words):
    with pytest.raises(InputError, match="the thing checked") as err:
        check_layout(PAPER_LAYOUT, got, "the thing checked")
    assert words in str(err.value), str(err.value)


def test_check_layout_passes_its_own_layout_through():
    lay = Layout(4, True)
    assert check_layout(lay, lay, "x") == lay
    assert check_layout(lay, np.zeros(lay.n_params), "p") == lay
    check_state(lay, np.zeros((lay.nx, 3)), "states")
    with pytest.raises(InputError, match=r"x0 has 8 state entries; the model is of layout 12 states \(4 "):
        check_state(lay, np.zeros(8), "x0")
    assert layout_for(load_subject("R")) == PAPER_LAYOUT
