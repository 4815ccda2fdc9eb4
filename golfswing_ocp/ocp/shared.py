"""One torque profile for several subjects: the weighted sum of their composed objectives.

Each subject keeps its own transcription (:func:`~.transcription.transcribe` of its own
structure: its own states, release and impact times, its composed terms and constraints); the
torque is one decision, a piecewise-linear function of time on a shared grid of knots over
``[0, t_max]``, the same for every subject from the start of its downswing. A subject's node
torques are that function at its node times (which move with its release and impact times),
so between two knots inside one of its intervals the subject's transcription sees the chord
of its node values; the hard-law re-simulation of the shared profile itself, for each subject,
measures what that costs (it must agree within the settings' tolerance, as for every problem).

The shared torque's bounds are the settings' (every subject's must be the same):
``|tau| <= max_n_m`` and ``|dtau/dt| <= max_rate_n_m_s`` on the knots, which bound the
function everywhere; the subjects' own rate rows, implied by them, are left unbounded (kept in
``g`` with their names, so each subject's rows are its transcription's).

The route is :func:`~.solver.solve`'s, its pieces shared: the same initial guesses, variable
bounds, NLP parameters and IPOPT options per subject, the same result assembly, failure report
and verification (:func:`~.solver.verify_result` on the shared profile).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ..errors import InputError
from .compiled import pieces_for
from .compose import TorqueProblem
from .problem import OcpError, OcpProblem
from .result import OcpResult
from .solver import Nlp, Prepared, assemble, failure_message, ipopt_options, prepare, verify_result
from .transcription import Constraints, transcribe

__all__ = ["SharedResult", "SharedTorque"]

#: the labels of a subject's own torque-rate rows, left unbounded (the knots' rows bound the torque)
_OWN_RATE_ROWS = ("torque rate", "wrist torque rate")
#: the settings every subject of a shared torque must have alike
_SAME_SETTINGS = ("torque", "wrist_torque", "t_min", "t_max", "parameterisation", "intervals", "substeps")


@dataclass
class SharedResult:
    """The shared optimum: the knots' torques, the objective and each subject's verified result.

    ``results[name]`` is an :class:`OcpResult` per subject (its node torques are the shared
    profile at its nodes; its ``resim`` is the hard-law simulation of the shared profile).
    """

    status: str
    success: bool
    iterations: int
    solve_time: float
    objective: float
    t: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray | None
    results: dict[str, OcpResult]

    def torque_function(self, which: int = 1):
        """The shared torque (1: shoulder, 2: wrist) as a vectorised function of time."""
        values = self.tau1 if which == 1 else self.tau2
        return None if values is None else (lambda t: np.interp(t, self.t, values))


@dataclass
class _Part:
    """One subject's prepared numbers (as :func:`~.solver.solve` makes them), its transcription's
    functions and its constraint bounds (its own rate rows unbounded)."""

    prep: Prepared
    nlp: Nlp
    lbg: np.ndarray
    ubg: np.ndarray


class SharedTorque:
    """One torque profile that minimises the weighted sum of several subjects' objectives.

    Parameters
    ----------
    problems : sequence of TorqueProblem
        One per subject, each with its objective terms (e.g. ``maximize(tp.head_speed)``) and
        constraints; all of the same settings' torque bounds, horizon and grid, piecewise-linear.
    weights : sequence of float, optional
        The objective's weight per subject (default: ``1 / len(problems)``, the average).
    knots : int, optional
        Knots of the shared torque over ``[0, t_max]`` (default: the settings' intervals + 1).

    Raises
    ------
    InputError
        Fewer than two problems, subjects named twice, weights of another length or negative,
        settings that differ in the torque bounds, horizon or parameterisation.

    Examples
    --------
    >>> from golfswing_ocp.ocp import SharedTorque, TorqueProblem, load_problem
    >>> settings = load_problem("H1_max_head_speed").with_grid(20, 5)
    >>> problems = [TorqueProblem(h, settings=settings) for h in ("H1", "H2")]
    >>> for tp in problems:
    ...     tp.maximize(tp.head_speed)
    >>> shared = SharedTorque(problems)
    >>> result = shared.solve()  # doctest: +SKIP
    """

    def __init__(self, problems: Sequence[TorqueProblem], weights: Sequence[float] | None = None,
                 *, knots: int | None = None):  # fmt: skip
        if len(problems) < 2:
            raise InputError(f"a shared torque needs at least two subjects' problems, got {len(problems)}")
        self.problems = [tp.problem() for tp in problems]
        names = [p.subject.name for p in self.problems]
        if len(set(names)) != len(names):
            raise InputError(f"a shared torque's subjects must differ, got {names}")
        w = [1.0 / len(problems)] * len(problems) if weights is None else [float(x) for x in weights]
        if len(w) != len(problems) or not all(math.isfinite(x) and x >= 0 for x in w) or not any(w):
            raise InputError(f"weights must be {len(problems)} non-negative numbers, not all 0, "
                             f"got {weights}")  # fmt: skip
        self.weights = w
        first = self.problems[0]
        for p in self.problems[1:]:
            for what in _SAME_SETTINGS:
                mine, theirs = getattr(p, what), getattr(first, what)
                if mine != theirs:
                    raise InputError(f"{p.name}: its {what} ({mine}) differs from {first.name}'s ({theirs}); "
                                     "a shared torque needs the same settings")  # fmt: skip
        for p in self.problems:
            if p.parameterisation != "piecewise_linear":
                raise InputError(f"{p.name}: a shared torque is piecewise linear in time; give settings "
                                 "with torque.parameterisation = 'piecewise_linear'")  # fmt: skip
            if p.ei_bounds is not None or p.subject.club.kinematics == "fourth_order":
                raise InputError(f"{p.name}: a shared torque is solved for a fixed, second-order shaft")
        n_knots = first.intervals + 1 if knots is None else knots
        if isinstance(n_knots, bool) or not isinstance(n_knots, int) or n_knots < 3:
            raise InputError(f"knots must be an integer >= 3, got {knots!r}")
        self.t_knots = np.linspace(0.0, first.t_max, n_knots)

    def solve(self, *, verify: bool = True, raise_on_failure: bool = True) -> SharedResult:
        """Build the joint NLP, solve it with IPOPT and verify every subject by re-simulation.

        Returns
        -------
        SharedResult
            The shared torque, the objective and each subject's :class:`OcpResult`.

        Raises
        ------
        OcpError
            IPOPT did not converge, or a subject's re-simulation of the shared torque disagrees
            with its prediction by more than its tolerance (``raise_on_failure``).
        """
        t0 = time.perf_counter()
        first = self.problems[0]
        wrist = first.wrist_torque is not None
        n_k = self.t_knots.size
        V1 = ca.MX.sym("tau1_knots", n_k)
        V2 = ca.MX.sym("tau2_knots", n_k) if wrist else None
        z_syms, parts, J, g_blocks, names = [], [], 0, [], []
        lbz, ubz, z0, lbg, ubg = [], [], [], [], []
        for problem, weight in zip(self.problems, self.weights, strict=True):
            part = self._part(problem)
            parts.append(part)
            nz = part.prep.lay.i_u1
            z = ca.MX.sym(f"z_{problem.subject.name}", nz)  # T1, T2 and the states
            z_syms.append(z)
            w = ca.vertcat(z, *self._node_torques(part, z, V1, V2))
            tr_J, tr_g = part.nlp.f_fn(w, part.prep.P), part.nlp.g_fn(w, part.prep.P)
            J = J + weight * tr_J
            g_blocks.append(tr_g)
            names += [f"{problem.subject.name}: {n}" for n in part.nlp.g_names]
            lbg.append(part.lbg)
            ubg.append(part.ubg)
            lbz.append(part.prep.lbx[:nz])
            ubz.append(part.prep.ubx[:nz])
            z0.append(part.prep.initial_guess()[:nz])
        knots = Constraints()
        dt = float(self.t_knots[1] - self.t_knots[0])
        inputs = ((V1, first.torque, "shared torque rate"),
                  (V2, first.wrist_torque, "shared wrist torque rate"))  # fmt: skip
        for V, bounds, who in inputs:
            if V is None:
                continue
            step = bounds.max_rate * dt
            knots.add(V[1:] - V[:-1], -step, step, [f"{who}, knot {j}" for j in range(1, n_k)])
        k_lo, k_hi = knots.bounds({})
        V = ca.vertcat(V1, V2) if wrist else V1
        x = ca.vertcat(*z_syms, V)
        g = ca.vertcat(*g_blocks, knots.g)
        names += knots.names
        lbx = np.concatenate([*lbz, *self._knot_bounds()])
        ubx = np.concatenate([*ubz, *self._knot_bounds(upper=True)])
        x0 = np.concatenate([*z0, self._knot_guess(), np.zeros(n_k if wrist else 0)])
        lbg_all, ubg_all = np.concatenate([*lbg, k_lo]), np.concatenate([*ubg, k_hi])
        solver = ca.nlpsol("golf_shared", "ipopt", {"x": x, "f": J, "g": g},
                           {"ipopt": ipopt_options(first.solver, False), "print_time": False,
                            "record_time": True})  # fmt: skip
        setup = time.perf_counter() - t0
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg_all, ubg=ubg_all)
        stats = solver.stats()
        xs = np.array(sol["x"]).ravel()
        lam_x, lam_g = np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()
        tau1 = xs[-n_k * (2 if wrist else 1) :][:n_k]
        tau2 = xs[-n_k:] if wrist else None
        results, iz, ig = {}, 0, 0
        for part in parts:
            nz, ng = part.prep.lay.i_u1, len(part.nlp.g_names)
            w_num = np.concatenate([xs[iz : iz + nz], *self._node_values(part, xs[iz : iz + nz], tau1, tau2)])
            f_i = float(part.nlp.f_fn(w_num, part.prep.P))
            lx = np.concatenate([lam_x[iz : iz + nz], np.zeros(w_num.size - nz)])
            sol_i = {"x": w_num, "f": f_i, "lam_x": lx, "lam_g": lam_g[ig : ig + ng]}
            r = assemble(part.prep, part.nlp, sol_i, stats, part.lbg, part.ubg)
            r.setup_time = setup
            r.meta["shared_torque"] = {"t": self.t_knots, "tau1": tau1, "tau2": tau2}
            results[part.prep.problem.subject.name] = r
            iz, ig = iz + nz, ig + ng
        out = SharedResult(str(stats["return_status"]), bool(stats["success"]), int(stats["iter_count"]),
                           float(stats["t_wall_total"]), float(sol["f"]), self.t_knots, tau1, tau2,
                           results)  # fmt: skip
        if not out.success:
            if raise_on_failure:
                worst = max(results.values(), key=lambda r: r.violations[0][1] if r.violations else 0.0)
                raise OcpError(f"shared torque over {list(results)}: " + failure_message(worst), worst)
            return out
        if verify:
            for part in parts:
                problem = part.prep.problem
                self._verify(problem, results[problem.subject.name], out, raise_on_failure)
            out.success = all(r.success for r in results.values())
            if not out.success:
                out.status = "Verification_Failed"
        return out

    # ----------------------------------------------------------------------------------------
    def _part(self, problem: OcpProblem) -> _Part:
        """One subject's transcription and numbers, as :func:`~.solver.solve` makes them."""
        prep = prepare(problem)
        pieces = pieces_for(prep.s.substeps, prep.s.variant)
        tr = transcribe(prep.s, pieces)
        w, P = tr.w, tr.P
        f_fn, g_fn = ca.Function("ocp_f", [w, P], [tr.J]), ca.Function("ocp_g", [w, P], [tr.constraints.g])
        parts_fn = ca.Function("ocp_parts", [w, P], list(tr.parts))
        nlp = Nlp(None, f_fn, g_fn, parts_fn, tr.constraints, tr.x_names, 0.0, pieces.compiled)
        lbg, ubg = prep.constraint_bounds(tr.constraints)
        own = np.array([n.startswith(_OWN_RATE_ROWS) for n in tr.constraints.names])
        lbg[own], ubg[own] = -np.inf, np.inf  # implied by the knots' rate rows
        return _Part(prep, nlp, lbg, ubg)

    def _hat(self, t_nodes):
        """The knots' hat functions at the node times (rows: nodes, columns: knots)."""
        dt = float(self.t_knots[1] - self.t_knots[0])
        j = np.arange(self.t_knots.size)
        if isinstance(t_nodes, np.ndarray):
            return np.maximum(0.0, 1.0 - np.abs(t_nodes[:, None] / dt - j[None, :]))
        n = t_nodes.shape[0]
        return ca.fmax(0, 1 - ca.fabs(ca.repmat(t_nodes / dt, 1, j.size) - ca.repmat(ca.DM(j).T, n, 1)))

    @staticmethod
    def _times(part: _Part, T1, T2):
        s = part.prep.s
        a, b = np.arange(s.n1 + 1) / s.n1, np.arange(1, s.n2 + 1) / s.n2
        if isinstance(T1, float):
            return np.concatenate([T1 * a, T1 + T2 * b])
        return ca.vertcat(T1 * a, T1 + T2 * b)

    def _node_torques(self, part: _Part, z: ca.MX, V1: ca.MX, V2: ca.MX | None) -> list[ca.MX]:
        B = self._hat(self._times(part, z[0], z[1]))
        return [ca.mtimes(B, V1)] + ([ca.mtimes(B, V2)] if V2 is not None else [])

    def _node_values(self, part: _Part, z: np.ndarray, tau1: np.ndarray, tau2: np.ndarray | None) -> list:
        B = self._hat(self._times(part, float(z[0]), float(z[1])))
        return [B @ tau1] + ([B @ tau2] if tau2 is not None else [])

    def _knot_bounds(self, upper: bool = False) -> list[np.ndarray]:
        """The knots' bounds ``-max..max``, the first pinned at 0 for a torque that starts at zero."""
        out = []
        for b in (self.problems[0].torque, self.problems[0].wrist_torque):
            if b is None:
                continue
            v = np.full(self.t_knots.size, b.max_torque if upper else -b.max_torque)
            if b.start_at_zero:
                v[0] = 0.0
            out.append(v)
        return out

    def _knot_guess(self) -> np.ndarray:
        """The mean of the subjects' trapezoids (each clipped to the bound) at the knots."""
        bound = self.problems[0].torque.max_torque
        return np.mean([p.subject.torque.scaled(min(p.subject.torque.peak, bound))(self.t_knots)
                        for p in self.problems], axis=0)  # fmt: skip

    def _verify(self, problem: OcpProblem, r: OcpResult, out: SharedResult, raise_on_failure: bool) -> None:
        """:func:`~.solver.verify_result` on the shared profile itself (its knots, not the node chords)."""
        shared = replace(r, t=out.t, tau1=out.tau1, tau2=out.tau2, parameterisation="piecewise_linear",
                         meta=dict(r.meta))  # fmt: skip
        try:
            verify_result(problem, shared, raise_on_failure)
        finally:
            r.resim, r.success, r.status = shared.resim, shared.success, shared.status
            if "verification" in shared.meta:
                r.meta["verification"] = shared.meta["verification"]
