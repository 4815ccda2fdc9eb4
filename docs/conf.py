"""Sphinx configuration of the golfswing_ocp docs site (build: see the README's Documentation)."""

from importlib.metadata import version as _version

project = "golfswing_ocp"
author = "the golfswing_ocp developers"
release = _version("golfswing_ocp")
copyright = "2026, " + author

extensions = [
    "sphinx.ext.autodoc",  # the API reference, from the docstrings
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",  # the docstrings' numpydoc sections (Parameters, Returns, Raises, Examples)
    "myst_nb",  # Markdown pages (docs/*.md) and the notebooks, executed, with their outputs
]

# .rst first: autosummary writes its generated API pages with the first suffix
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "notebooks/.ipynb_checkpoints", "**/__pycache__"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3  # the pages link to each other's sections (#tests, ...)

# the notebooks are stored without outputs (tests/test_notebooks.py holds that); the site shows
# them executed. A cell that raises fails the build, as it fails the suite.
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True

autosummary_generate = True
autosummary_ignore_module_all = False  # a module's __all__ is its API: private helpers stay out
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc's Parameters section says the types; the signature stays short
numpydoc_show_class_members = False  # autodoc lists them; numpydoc's table would repeat it
numpydoc_class_members_toctree = False

html_theme = "alabaster"  # Sphinx's own: no theme package to install
html_title = f"golfswing_ocp {release}"


def _skip_type_aliases(app, what, name, obj, skip, options):  # noqa: ANN001, ARG001
    """Type aliases (``Weights = dict[...]``) are documented where they are used: autodoc would
    format them as classes and fail on their generic signature."""
    import types
    import typing

    if isinstance(obj, (types.GenericAlias, typing._GenericAlias)):  # noqa: SLF001
        return True
    return None  # no verdict: the next handler, then autodoc's own, decide


def _skip_foreign_functions(app, what, name, obj, skip, options):  # noqa: ANN001, ARG001
    """A class member that is another library's function (the operation namespaces of
    ``golfswing_ocp.swing.events`` hold numpy's and CasADi's) is documented by that library:
    autodoc cannot read a ufunc's or a SWIG function's signature."""
    module = getattr(obj, "__module__", None) or ""
    foreign = callable(obj) and not isinstance(obj, type) and not module.startswith("golfswing_ocp")
    if what == "class" and foreign:
        return True
    return None


def setup(app):  # noqa: ANN001, ANN201
    app.connect("autodoc-skip-member", _skip_type_aliases)
    app.connect("autodoc-skip-member", _skip_foreign_functions)
