"""The non-numeric C text of the generated code, as ``string.Template`` files (package data).

CasADi's CodeGenerator writes every number the model computes; these files hold what surrounds
it: the codegen project's config header, tables, Makefile and README (``codegen_*.in``) and the
lane kernel's wrapper (``lanekernel.c.in``). A placeholder is ``${name}``; any other ``$`` (a
Makefile's ``$(CC)``, a shell's ``$(nproc)``) is text. :func:`render` fills every placeholder
and refuses a missing or an unused value, so that a template and its caller cannot drift apart
silently.
"""

from __future__ import annotations

import string
from functools import lru_cache
from importlib import resources

__all__ = ["render"]


class _Text(string.Template):
    # only the braced form substitutes: a bare ``$`` is Make's and the shell's own
    pattern = r"\$(?:(?P<escaped>(?!))|(?P<named>(?!))|\{(?P<braced>[a-z_][a-z0-9_]*)\}|(?P<invalid>(?!)))"


@lru_cache(maxsize=16)
def _template(name: str) -> _Text:
    return _Text((resources.files(__name__) / name).read_text(encoding="utf-8"))


def render(template: str, /, **values: object) -> str:
    """The template file ``template`` with each ``${key}`` replaced by ``str(values[key])``.

    Raises
    ------
    KeyError : the template has a placeholder without a value, or a value has no placeholder.
    """
    tpl = _template(template)
    wanted = set(tpl.get_identifiers())
    if wanted != set(values):
        missing, unused = sorted(wanted - set(values)), sorted(set(values) - wanted)
        raise KeyError(f"template {template}: no value for {missing}, no placeholder for {unused}")
    return tpl.substitute(values)
