"""Torque problems composed in Python: named expressions, ``minimize``/``maximize``, ``subject_to``.

In the style of rockit's ``ocp.add_objective`` / ``ocp.subject_to``: a :class:`TorqueProblem` on
one subject hands out named CasADi expressions of the transcription's quantities (the head speed
and the ball speed at impact, the release and impact times, every state of the model layout by
name and the torques ``tau1``/``tau2``, at a node, over the path or at impact); any CasADi
expression of them is an objective term or a constraint with its bounds and label.

They are placeholders: :class:`Terms` turns the sum of the objective terms and each constraint
into a Function of the placeholders, which the transcription calls on its own decision
expressions (:func:`~.transcription.transcribe`); each constraint's rows go through
:meth:`~.transcription.Constraints.add` with their bounds and label, so the bound vectors and
the names come from the same list as ``g``. The problem is an :class:`~.problem.OcpProblem`
with those terms, solved, compiled and verified (hard-law re-simulation) by
:func:`~.solver.solve`, the route of every problem file: a problem file is the front end whose
default terms are its ``[objective]`` (``-w_speed v + w_effort int tau^2 + w_change int
tau'^2``) and its constraints (:meth:`TorqueProblem.from_problem`).

The ball speed is the 1-D collision of :mod:`golfswing_ocp.impact`, a head of mass ``m_h`` with
a free ball at rest of mass ``m_b``: ``v_ball = (1 + e) m_h / (m_h + m_b) v_head``, with the
head's mass, the ball's mass and the restitution ``e`` from the subject's club file (its
``[impact]`` keys, their sources in its comments).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import InputError
from ..impact import ball_speed
from ..model import Layout, parameter_vector
from ..params import Subject, load_subject
from .problem import Objective, OcpProblem, load_problem
from .result import OcpResult
from .solver import solve
from .transcription import Constraints

__all__ = ["QUANTITIES", "TorqueProblem", "Terms"]

#: the transcription's quantities a composed term is a Function of, in its input order
QUANTITIES = ("X", "tau1", "tau2", "release_time", "impact_time", "head_speed")
TORQUES = ("tau1", "tau2")


@dataclass(frozen=True, eq=False)
class _Row:
    fn: ca.Function
    lower: float
    upper: float
    labels: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Terms:
    """A composed problem's objective terms and constraints, as Functions of :data:`QUANTITIES`.

    Equal (and hashed) by ``key``, a digest of the serialised Functions, bounds and labels: they
    change the NLP, so they are part of its :class:`~.transcription.Structure`, the solver
    cache's key.
    """

    objective: ca.Function | None
    constraints: tuple[_Row, ...]
    key: str

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Terms) and other.key == self.key

    def __hash__(self) -> int:
        return hash(self.key)

    def apply(self, quantities: dict[str, ca.MX], c: Constraints) -> ca.MX:
        """Add the constraint rows to ``c`` (with their bounds and labels); return the objective."""
        args = [quantities[name] for name in QUANTITIES]
        for row in self.constraints:
            c.add(row.fn(*args), row.lower, row.upper, row.labels)
        return ca.MX(0) if self.objective is None else self.objective(*args)

    def without_objective(self) -> Terms:
        """The constraints alone (the fastest-swing diagnosis keeps them, not the objective)."""
        return _terms(None, self.constraints)


def _terms(objective: ca.Function | None, rows: tuple[_Row, ...]) -> Terms:
    h = hashlib.sha256()
    for fn in ([objective] if objective is not None else []) + [r.fn for r in rows]:
        h.update(fn.serialize().encode())
    for r in rows:
        h.update(repr((r.lower, r.upper, r.labels)).encode())
    return Terms(objective, rows, h.hexdigest()[:16])


class TorqueProblem:
    """A torque problem on one subject, composed in Python and solved as problem files are.

    The problem takes its horizon, grid, torque bounds, limits, stopper, start, ball, solver and
    verification settings from ``settings`` (a problem file or an :class:`OcpProblem`), and none
    of its objective: the objective is the sum of the terms given to :meth:`minimize` and
    :meth:`maximize`, the constraints the file's plus those of :meth:`subject_to`.

    Parameters
    ----------
    subject : Subject or str
        The robot or golfer (a :class:`~golfswing_ocp.params.Subject` or its name, ``'R'``).
    settings : OcpProblem, str or Path
        The problem whose settings are used (a shipped problem's name, ``'R_max_head_speed'``).
    name : str, optional
        The problem's name in results (default ``<subject>_composed``).

    Raises
    ------
    InputError
        An unknown subject or problem file, or one the OCP cannot use.

    Examples
    --------
    >>> from golfswing_ocp.ocp import TorqueProblem
    >>> tp = TorqueProblem("R", settings="R_max_head_speed")
    >>> tp.maximize(tp.ball_speed)
    >>> tp.subject_to(tp.at_impact("beta"), -1.0, 1.0, "wrist angle at impact")
    >>> tp.nodes, tp.state_names[:2]
    (51, ('theta', 'beta'))
    >>> len(tp.problem().terms.constraints)
    1
    """

    def __init__(self, subject: Subject | str, settings: OcpProblem | str | Path, *, name: str | None = None):
        base = settings if isinstance(settings, OcpProblem) else load_problem(settings)
        subj = load_subject(subject) if isinstance(subject, str) else subject
        composed = Objective("composed", 0.0, 0.0, 0.0, None)
        base = replace(base.with_subject(subj), objective=composed, name=name or f"{subj.name}_composed")
        self._setup(base)

    @classmethod
    def from_problem(cls, problem: OcpProblem | str | Path) -> TorqueProblem:
        """The problem-file front end: the file's objective and constraints are the default terms.

        Parameters
        ----------
        problem : OcpProblem, str or Path
            A problem (:func:`load_problem`) or a problem file's name or path.

        Returns
        -------
        TorqueProblem
            With nothing composed yet, its :meth:`problem` is ``problem`` itself.

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem, load_problem
        >>> tp = TorqueProblem.from_problem("R_max_head_speed")
        >>> tp.problem() == load_problem("R_max_head_speed")
        True
        """
        out = cls.__new__(cls)
        out._setup(problem if isinstance(problem, OcpProblem) else load_problem(problem))
        return out

    def _setup(self, base: OcpProblem) -> None:
        if base.terms is not None:
            raise InputError(f"{base.name}: the problem is composed already; compose from its settings")
        self._base = base
        self.layout = Layout.of(parameter_vector(base.subject))
        n = base.intervals
        self._n_u = n + 1 if base.parameterisation == "piecewise_linear" else n
        self._symbols = {
            "X": ca.MX.sym("X", self.layout.nx, n + 1),
            "tau1": ca.MX.sym("tau1", self._n_u),
            "tau2": ca.MX.sym("tau2", self._n_u),
            "release_time": ca.MX.sym("release_time"),
            "impact_time": ca.MX.sym("impact_time"),
            "head_speed": ca.MX.sym("head_speed"),
        }
        self._objective: list[ca.MX] = []
        self._rows: list[tuple[ca.MX, float, float, tuple[str, ...]]] = []

    # ----------------------------------------------------------------------------------------
    # Named expressions
    # ----------------------------------------------------------------------------------------
    @property
    def subject(self) -> Subject:
        """The subject, posed as the settings pose it (start, wrist range, ball)."""
        return self._base.subject

    @property
    def state_names(self) -> tuple[str, ...]:
        """The states by name (the model layout's: theta, beta, q1..., then their rates)."""
        return self.layout.state_names

    @property
    def nodes(self) -> int:
        """The number of nodes (intervals + 1); node 0 is the start, the last one the impact."""
        return self._base.intervals + 1

    @property
    def head_speed(self) -> ca.MX:
        """The club head's speed at impact (m/s)."""
        return self._symbols["head_speed"]

    @property
    def ball_speed(self) -> ca.MX:
        """The ball's speed after impact (m/s): ``(1 + e) m_h / (m_h + m_b) v_head``, the 1-D
        collision of the head (mass ``m_h``) with a free ball at rest (:mod:`golfswing_ocp.impact`;
        ``e``, ``m_b`` and ``m_h`` from the subject's club)."""
        return ball_speed(self.head_speed, self.subject.club)

    @property
    def release_time(self) -> ca.MX:
        """The release: the time the stopper lets go of the wrist (s)."""
        return self._symbols["release_time"]

    @property
    def impact_time(self) -> ca.MX:
        """The impact time (s), the end of the horizon."""
        return self._symbols["impact_time"]

    def path(self, name: str) -> ca.MX:
        """A state or a torque at every node, a column vector.

        Parameters
        ----------
        name : str
            One of :attr:`state_names`, or ``'tau1'`` (shoulder) or ``'tau2'`` (wrist torque).
            A piecewise-constant torque has one value per interval (one fewer than the nodes).

        Returns
        -------
        casadi.MX
            The placeholder, to use in :meth:`minimize`, :meth:`maximize`, :meth:`subject_to`.

        Raises
        ------
        InputError
            An unknown name, or ``'tau2'`` for settings without ``[wrist_torque]``.

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem
        >>> tp = TorqueProblem("R", settings="R_max_head_speed")
        >>> tp.path("tau1").shape, tp.path("theta_dot").shape
        ((51, 1), (51, 1))
        """
        if name in TORQUES:
            if name == "tau2" and self._base.wrist_torque is None:
                raise InputError(f"{self._base.name}: 'tau2' (the wrist torque) is no input of these "
                                 "settings; give settings with a [wrist_torque] table")  # fmt: skip
            return self._symbols[name]
        if name not in self.state_names:
            known = ", ".join((*self.state_names, *TORQUES))
            raise InputError(f"{self._base.name}: unknown state or torque name {name!r}; one of {known}")
        return self._symbols["X"][self.state_names.index(name), :].T

    def at(self, name: str, node: int) -> ca.MX:
        """A state or a torque at one node (a piecewise-constant torque: at one interval).

        Parameters
        ----------
        name : str
            As in :meth:`path`.
        node : int
            0 (the start) to ``nodes - 1`` (the impact); a piecewise-constant torque's intervals
            are 0 to ``nodes - 2``.

        Returns
        -------
        casadi.MX
            A scalar placeholder.

        Raises
        ------
        InputError
            An unknown name, or a node out of range.

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem
        >>> tp = TorqueProblem("R", settings="R_max_head_speed")
        >>> tp.at("theta", 25).shape
        (1, 1)
        """
        values = self.path(name)
        count = values.shape[0]
        if isinstance(node, bool) or not isinstance(node, int | np.integer) or not 0 <= node < count:
            raise InputError(f"{self._base.name}: node {node!r} of {name!r} is out of range: "
                             f"0 to {count - 1}")  # fmt: skip
        return values[int(node)]

    def at_impact(self, name: str) -> ca.MX:
        """A state or a torque at impact (the last node; a piecewise-constant torque's last
        interval). Raises :class:`InputError` for an unknown name, as :meth:`path` does."""
        values = self.path(name)
        return values[values.shape[0] - 1]

    # ----------------------------------------------------------------------------------------
    # Objective and constraints
    # ----------------------------------------------------------------------------------------
    def minimize(self, expr: ca.MX | float) -> None:
        """Add the scalar ``expr`` (of this problem's named expressions) to the objective.

        Parameters
        ----------
        expr : casadi.MX
            A scalar CasADi expression of the placeholders this problem hands out.

        Raises
        ------
        InputError
            ``expr`` is not scalar, or uses symbols that are not this problem's.

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem
        >>> tp = TorqueProblem("R", settings="R_max_head_speed")
        >>> tp.minimize(1e-4 * ca.sumsqr(tp.path("tau1")) - tp.head_speed)
        """
        e = self._checked(expr, "minimize")
        if e.numel() != 1:
            raise InputError(f"{self._base.name}: minimize/maximize needs a scalar, got shape {e.shape}")
        self._objective.append(e)

    def maximize(self, expr: ca.MX | float) -> None:
        """Add ``-expr`` to the objective (see :meth:`minimize`).

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem
        >>> tp = TorqueProblem("R", settings="R_max_head_speed")
        >>> tp.maximize(tp.head_speed)
        """
        self.minimize(-self._checked(expr, "maximize"))

    def subject_to(self, expr: ca.MX, lower: float, upper: float, label: str) -> None:
        """Add the constraint ``lower <= expr <= upper`` (elementwise), named ``label``.

        Parameters
        ----------
        expr : casadi.MX
            A CasADi expression (any shape) of this problem's named expressions.
        lower, upper : float
            The bounds (``-inf`` / ``inf`` for one-sided rows), the same for every row.
        label : str
            The rows' name in the failure report and the result (a vector's rows are numbered).

        Raises
        ------
        InputError
            ``lower > upper``, a NaN bound, an empty label, or ``expr`` constant or of symbols
            that are not this problem's.

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem
        >>> tp = TorqueProblem("R", settings="R_max_head_speed")
        >>> tp.subject_to(tp.path("tau1"), -20.0, 20.0, "peak shoulder torque")
        """
        e = ca.vec(self._checked(expr, "subject_to"))
        lo, hi = (_bound(b, which, self._base.name) for b, which in ((lower, "lower"), (upper, "upper")))
        if lo > hi:
            raise InputError(f"{self._base.name}: subject_to {label!r}: lower = {lo:g} > upper = {hi:g}")
        if not isinstance(label, str) or not label:
            raise InputError(f"{self._base.name}: subject_to needs a non-empty label, got {label!r}")
        if not ca.symvar(e):
            raise InputError(f"{self._base.name}: subject_to {label!r}: the expression is a constant")
        rows = e.numel()
        labels = (label,) if rows == 1 else tuple(f"{label} [{i}]" for i in range(rows))
        self._rows.append((e, lo, hi, labels))

    def _checked(self, expr: ca.MX | float, what: str) -> ca.MX:
        if isinstance(expr, bool) or not isinstance(expr, ca.MX | int | float):
            raise InputError(f"{self._base.name}: {what} takes a CasADi MX expression of this problem's "
                             f"named expressions, got {type(expr).__name__}")  # fmt: skip
        e = ca.MX(expr)
        mine = list(self._symbols.values())
        for sym in ca.symvar(e):
            if not any(ca.is_equal(sym, s) for s in mine):
                raise InputError(
                    f"{self._base.name}: {what}: the expression uses the symbol {sym.name()!r}, which is "
                    "not one of this problem's (build it from this TorqueProblem's named expressions)"
                )
        return e

    # ----------------------------------------------------------------------------------------
    # The problem, its solve and its values
    # ----------------------------------------------------------------------------------------
    def problem(self) -> OcpProblem:
        """The :class:`OcpProblem` with the composed terms (the settings' own when none).

        Returns
        -------
        OcpProblem
            For :func:`~golfswing_ocp.ocp.solve` (or :meth:`solve`); ``.terms`` holds the terms.

        Raises
        ------
        InputError
            A problem composed from a subject with no objective term.
        """
        if not self._objective and self._base.objective.kind == "composed":
            raise InputError(f"{self._base.name}: nothing to optimise: add an objective term "
                             "(minimize or maximize)")  # fmt: skip
        if not self._objective and not self._rows:
            return self._base
        ins = [self._symbols[n] for n in QUANTITIES]
        objective = None
        if self._objective:
            objective = ca.Function("composed_objective", ins, [sum(self._objective[1:], self._objective[0])],
                                    list(QUANTITIES), ["J"])  # fmt: skip
        rows = tuple(_Row(ca.Function(f"composed_g{i}", ins, [e], list(QUANTITIES), ["g"]), lo, hi, labels)
                     for i, (e, lo, hi, labels) in enumerate(self._rows))  # fmt: skip
        return replace(self._base, terms=_terms(objective, rows))

    def solve(self, **options) -> OcpResult:
        """Solve and verify :meth:`problem` with :func:`~golfswing_ocp.ocp.solve` (its options).

        Returns
        -------
        OcpResult
            The optimum and its hard-law re-simulation, as for a problem file.

        Raises
        ------
        OcpError
            IPOPT failed or the re-simulation disagrees (as :func:`~golfswing_ocp.ocp.solve`).

        Examples
        --------
        >>> from golfswing_ocp.ocp import TorqueProblem, load_problem
        >>> tp = TorqueProblem("R", settings=load_problem("R_max_head_speed").with_grid(20, 5))
        >>> tp.maximize(tp.ball_speed)
        >>> result = tp.solve()
        >>> bool(abs(tp.value(tp.ball_speed, result) / result.head_speed - 1.0365) < 1e-3)
        True
        """
        return solve(self.problem(), **options)

    def value(self, expr: ca.MX, result: OcpResult) -> float | np.ndarray:
        """The value of ``expr`` (of this problem's named expressions) at a solve's ``result``.

        Raises
        ------
        InputError
            ``expr`` is not of this problem's symbols, or ``result`` is of another grid.
        """
        e = self._checked(expr, "value")
        if result.x.shape != (self.nodes, self.layout.nx) or result.tau1.size != self._n_u:
            raise InputError(f"{self._base.name}: the result is of another grid or layout")
        tau2 = result.tau2 if result.tau2 is not None else np.zeros(self._n_u)
        ins = [self._symbols[n] for n in QUANTITIES]
        fn = ca.Function("composed_value", ins, [e])
        out = np.array(fn(result.x.T, result.tau1, tau2, result.release_time, result.impact_time,
                          result.head_speed))  # fmt: skip
        return float(out[0, 0]) if out.size == 1 else out.ravel()


def _bound(b: float, which: str, name: str) -> float:
    number = not isinstance(b, bool) and isinstance(b, int | float | np.floating | np.integer)
    if not number or math.isnan(b):
        raise InputError(f"{name}: subject_to's {which} bound must be a number (or +-inf), got {b!r}")
    return float(b)
