"""The layout object the model owns (issue 19): its sizes and indices agree with the graph's
own names and shapes, for every variant the model supports."""

import itertools

import numpy as np
import pytest

from golfswing_ocp.model import MASS_MARGIN_MIN, PAPER_LAYOUT, Layout, build_model, layout_of
from golfswing_ocp.params import MAX_MODES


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
