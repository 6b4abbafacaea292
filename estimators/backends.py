"""Solver backends for window problems: the IPOPT reference and the fast batched solver.

Both take the same :class:`WindowProblem` (one CasADi description of cost and constraints), a
``(B, n_z)`` initial guess and the ``(B, n_p)`` packed parameters, and return a
:class:`SolveResult`. Neither raises on a problem that fails: it is reported per problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from estimators.interior_point import SolverSettings, build_iteration
from estimators.kernel import Kernel
from estimators.problem import WindowProblem

BACKENDS = ("fast", "casadi")
FEASIBILITY_TOL = 1e-7  # m: a constraint value above this counts as violated
# IPOPT's "search direction becomes too small" means no progress is left at machine precision
IPOPT_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Search_Direction_Becomes_Too_Small")


@dataclass(frozen=True)
class SolveResult:
    """Per-problem outcome: ``z`` ``(B, n_z)``, and ``converged``, ``iterations`` and ``cost``
    (``r^T r / 2`` at ``z``) ``(B,)``."""

    z: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray


class IpoptBackend:
    """Reference backend: CasADi ``nlpsol`` with IPOPT (exact Hessian), one problem per call."""

    name = "casadi"

    def __init__(self, tol: float = 1e-10, max_iter: int = 500) -> None:
        self.options = {
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
        }
        self._solvers: dict[WindowProblem, ca.Function] = {}

    def _solver(self, problem: WindowProblem) -> ca.Function:
        if problem not in self._solvers:
            z, p = problem.symbols
            nlp = {"x": z, "p": p, "f": 0.5 * ca.sumsqr(problem.residuals), "g": problem.constraints}
            self._solvers[problem] = ca.nlpsol("mhe", "ipopt", nlp, self.options)
        return self._solvers[problem]

    def solve(self, problem: WindowProblem, z0: np.ndarray, p: np.ndarray) -> SolveResult:
        solver = self._solver(problem)
        m = problem.constraints.numel()
        z, cost = np.empty_like(z0), np.full(len(z0), np.nan)
        converged = np.zeros(len(z0), dtype=bool)
        iterations = np.zeros(len(z0), dtype=int)
        for b in range(len(z0)):
            try:
                sol = solver(x0=z0[b], p=p[b], lbg=-np.inf * np.ones(m), ubg=np.zeros(m))
                stats = solver.stats()
                z[b], cost[b] = np.asarray(sol["x"]).ravel(), float(sol["f"])
                converged[b] = stats["return_status"] in IPOPT_CONVERGED
                iterations[b] = stats["iter_count"]
            except RuntimeError:  # IPOPT's own evaluation errors: report, never raise
                z[b] = np.nan
        return SolveResult(z, converged & np.isfinite(z).all(1), iterations, cost)


@dataclass
class FastBackend:
    """Fast batched backend: all ``B`` problems in one call of a compiled kernel.

    Every problem is first solved without constraints by Levenberg-Marquardt; the problems whose
    solution violates a constraint (or did not converge) are solved again, with all constraints,
    by the primal-dual interior-point iteration (see :mod:`estimators.interior_point`). An
    inactive constraint does not change the minimizer, so the answer is the constrained one.

    Attributes:
        settings: iteration limits and tolerances.
        compile: generate and compile C (cached); ``False`` uses CasADi's virtual machine.
    """

    settings: SolverSettings = field(default_factory=SolverSettings)
    compile: bool = True
    name = "fast"

    def __post_init__(self) -> None:
        self._kernels: dict[tuple[WindowProblem, bool], Kernel] = {}

    def kernel(self, problem: WindowProblem, constrained: bool) -> Kernel:
        key = (problem, constrained)
        if key not in self._kernels:
            self._kernels[key] = Kernel(build_iteration(problem, constrained, self.settings), self.compile)
        return self._kernels[key]

    def solve(self, problem: WindowProblem, z0: np.ndarray, p: np.ndarray) -> SolveResult:
        s = self.settings
        z, max_g, cost, iters = self.kernel(problem, False).run(z0, p, s.lm_max_iter)
        converged = (iters < s.lm_max_iter) & (max_g <= -FEASIBILITY_TOL) & np.isfinite(z).all(1)
        redo = ~converged
        if problem.constraints.numel() and redo.any():
            zc, max_gc, cost_c, iters_c = self.kernel(problem, True).run(z0[redo], p[redo], s.max_iter)
            z, cost, iters = z.copy(), cost.copy(), iters.copy()
            z[redo], cost[redo], iters[redo] = zc, cost_c, s.lm_max_iter + iters_c
            converged[redo] = (iters_c < s.max_iter) & (max_gc <= FEASIBILITY_TOL) & np.isfinite(zc).all(1)
        return SolveResult(z, converged, iters, cost)


def make_backend(name: str, **options) -> IpoptBackend | FastBackend:
    """Backend by name: ``"fast"`` (default) or ``"casadi"`` (IPOPT reference)."""
    if name == "fast":
        return FastBackend(**options)
    if name == "casadi":
        return IpoptBackend(**options)
    raise ValueError(f"backend: must be one of {BACKENDS}, got {name!r}")
