"""One iteration of the fast solver, built symbolically from a :class:`WindowProblem`.

Unconstrained, the iteration is a damped Newton step on the exact Hessian of the cost (Gauss-
Newton converges only linearly, at rates near 0.5, when a master is close and ranges are noisy),
with Levenberg-Marquardt damping scaled by the Gauss-Newton diagonal. With constraints it is a
primal-dual interior-point step (slacks ``s``, multipliers ``lam``, barrier ``mu``) on the same
damped Hessian plus the constraints' curvature; a step is taken
only if it lowers the l1 merit function ``f - mu sum(log s) + nu ||g + s||_1``, otherwise the
damping grows (the globalization that plain Gauss-Newton lacks with a 30 m prior). Every Hessian
here is block tridiagonal in the nodes (2 x 2 blocks) with a dense border for the bias parameters
every node shares, and the linear system is solved with a block Thomas sweep and the border's
Schur complement, so the cost is linear in the window length.

The iteration state is one vector ``v = (z, s, lam, mu, nu, delta, sum(log s), last)``, ``last``
the length of the last step taken (0 before the first); a problem is done when its Newton step is
shorter than ``step_tol`` and, with constraints, the slacks are feasible and complementary within
``tol``. Without constraints it is also done once a step converging at least linearly predicts
the next one shorter than ``step_tol`` (``step^2 / last <= step_tol``): Newton's convergence is
quadratic there, so that saves the last iteration of most solves. After that the step returns
``v`` unchanged, so iterating further is harmless. Every function's output is dense: the
compiled driver reads them as plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from estimators.problem import WindowProblem


@dataclass(frozen=True)
class SolverSettings:
    """Settings of the fast solver.

    Attributes:
        tol: feasibility (m) and complementarity that count as converged; ``mu`` stops at tol / 10.
        step_tol: m, a Newton step this short (with little damping) counts as converged.
        max_iter: iteration cap of the interior-point phase.
        lm_max_iter: iteration cap of the unconstrained Levenberg-Marquardt phase.
        mu_init: initial barrier parameter.
        damping_init: initial Levenberg-Marquardt damping (relative to the Hessian diagonal).
    """

    tol: float = 1e-9
    step_tol: float = 1e-8
    max_iter: int = 200
    lm_max_iter: int = 200
    mu_init: float = 0.1
    damping_init: float = 1e-4

    def __post_init__(self) -> None:
        if not 0 < self.tol < 1:
            raise ValueError(f"tol: must be in (0, 1), got {self.tol}")
        for name in ("max_iter", "lm_max_iter"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not self.mu_init > 0 or not self.damping_init > 0:
            raise ValueError("mu_init, damping_init: must be > 0")


@dataclass(frozen=True)
class IterationFunctions:
    """CasADi functions of one problem: ``init(z0, p) -> v``, ``step(v, p) -> (v, done)`` and
    ``finish(v, p) -> (z, max_g, cost)``."""

    init: ca.Function
    step: ca.Function
    finish: ca.Function

    @property
    def functions(self) -> list[ca.Function]:
        return [self.init, self.step, self.finish]


_DAMPING_MIN, _DAMPING_MAX, _SLACK_MIN = 1e-12, 1e12, 1e-1
_CSE = {"cse": True}  #: common subexpressions computed once (about 15 % fewer operations)
_STATIONARITY_FLOOR = 1e-7  # round-off level of the gradient; below it the barrier counts as solved


def _inv2(m: ca.SX) -> ca.SX:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return ca.vertcat(ca.horzcat(m[1, 1], -m[0, 1]), ca.horzcat(-m[1, 0], m[0, 0])) / det


def solve_block_tridiagonal(h: ca.SX, b: ca.SX, nodes: int, border: int = 0) -> tuple[ca.SX, ca.SX]:
    """Solve ``h x = b`` for symmetric ``h`` whose first ``2 nodes`` rows are block tridiagonal
    (``2 x 2`` blocks: the nodes) and whose last ``border`` rows and columns are dense (the
    parameters every node shares): a block Thomas sweep with ``border + 1`` right-hand sides, then
    the ``border x border`` Schur complement.

    Returns ``x`` and whether ``h`` is positive definite (every pivot block and the Schur complement are).
    """
    m = 2 * nodes
    blk = [slice(2 * i, 2 * i + 2) for i in range(nodes)]
    rhs_all = ca.horzcat(b[:m], h[:m, m:]) if border else b[:m]  # the sweep solves A [x_b, Y] = [b, B]
    pivots, inverses, rhs = [h[blk[0], blk[0]]], [], [rhs_all[blk[0], :]]
    for i in range(1, nodes):
        inverses.append(_inv2(pivots[-1]))
        e = h[blk[i - 1], blk[i]]
        pivots.append(h[blk[i], blk[i]] - e.T @ inverses[-1] @ e)
        rhs.append(rhs_all[blk[i], :] - e.T @ inverses[-1] @ rhs[-1])
    inverses.append(_inv2(pivots[-1]))
    x = [None] * nodes
    x[-1] = inverses[-1] @ rhs[-1]
    for i in range(nodes - 2, -1, -1):
        x[i] = inverses[i] @ (rhs[i] - h[blk[i], blk[i + 1]] @ x[i + 1])
    minors = [q[0, 0] for q in pivots] + [q[0, 0] * q[1, 1] - q[0, 1] * q[1, 0] for q in pivots]
    solved = ca.vertcat(*x)
    if not border:
        return solved, ca.mmin(ca.vertcat(*minors)) > 0
    x_b, y = solved[:, 0], solved[:, 1:]
    coupling = h[:m, m:]
    schur = h[m:, m:] - coupling.T @ y
    d_theta, pivots_s = _cholesky_solve(schur, b[m:] - coupling.T @ x_b)
    return ca.vertcat(x_b - y @ d_theta, d_theta), ca.mmin(ca.vertcat(*minors, pivots_s)) > 0


def _cholesky_solve(a: ca.SX, b: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Solve the small symmetric ``a x = b`` by an ``L D L^T`` factorization; also returns the
    pivots ``D`` (all ``> 0`` exactly when ``a`` is positive definite)."""
    n = a.shape[0]
    low = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = a[j, j] - sum((low[j][k] ** 2 * d[k] for k in range(j)), ca.SX(0))
        for i in range(j + 1, n):
            low[i][j] = (a[i, j] - sum((low[i][k] * low[j][k] * d[k] for k in range(j)), ca.SX(0))) / d[j]
    y = [None] * n
    for i in range(n):
        y[i] = b[i] - sum((low[i][k] * y[k] for k in range(i)), ca.SX(0))
    x = [None] * n
    for i in range(n - 1, -1, -1):
        x[i] = y[i] / d[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))
    return ca.vertcat(*x), ca.vertcat(*d)


def _step_to_boundary(value: ca.SX, delta: ca.SX, tau: ca.SX) -> ca.SX:
    """Largest ``alpha <= 1`` with ``value + alpha delta >= (1 - tau) value`` (fraction to boundary)."""
    ratios = ca.if_else(delta < 0, -tau * value / delta, 1.0)
    return ca.fmin(1.0, ca.mmin(ratios))


def build_iteration(problem: WindowProblem, constrained: bool, settings: SolverSettings) -> IterationFunctions:
    """The init/step/finish functions of the fast solver for ``problem``.

    ``constrained=False`` iterates on the unconstrained problem (the Levenberg-Marquardt phase);
    ``finish`` still reports the largest constraint value of the full problem.
    """
    z_sym, p = problem.symbols
    nz = problem.n_z
    g_all = problem.constraints
    g_expr = g_all if constrained else ca.SX(0, 1)
    m = g_expr.numel()
    res = ca.Function("res", [z_sym, p], [problem.residuals])
    cost = 0.5 * ca.dot(problem.residuals, problem.residuals)
    res_jac = ca.Function(
        "res_jac",
        [z_sym, p],
        [problem.residuals, ca.jacobian(problem.residuals, z_sym), ca.hessian(cost, z_sym)[0]],
    )
    con = ca.Function("con", [z_sym, p], [g_expr])
    lam_sym = ca.SX.sym("lam", m)
    con_derivs = ca.Function(
        "con_derivs",
        [z_sym, lam_sym, p],
        [g_expr, ca.jacobian(g_expr, z_sym), ca.hessian(ca.dot(lam_sym, g_expr), z_sym)[0]],
    )
    max_g = ca.Function("max_g", [z_sym, p], [ca.mmax(g_all) if g_all.numel() else ca.SX(-1.0)])

    def unpack(v):
        z, s, lam = v[:nz], v[nz : nz + m], v[nz + m : nz + 2 * m]
        mu, nu, delta, logsum, last = (v[nz + 2 * m + k] for k in range(5))
        return z, s, lam, mu, nu, delta, logsum, last

    # init: slacks from the constraint values at the guess (feasible or not), lam = mu / s
    z0 = ca.SX.sym("z0", nz)
    s0 = ca.fmax(-con(z0, p), _SLACK_MIN)
    mu0 = ca.SX(settings.mu_init)
    v0 = ca.vertcat(z0, s0, mu0 / s0, mu0, 1.0, settings.damping_init, ca.sum1(ca.log(s0)), 0.0)
    init = ca.Function("coop_auv_init", [z0, p], [ca.densify(v0)], _CSE)

    v = ca.SX.sym("v", nz + 2 * m + 5)
    z, s, lam, mu, nu, delta, logsum, last = unpack(v)
    r, jr, hess = res_jac(z, p)
    f, grad = 0.5 * ca.dot(r, r), jr.T @ r
    converged_duals = ca.SX(1)
    if m:
        g, jg, hess_g = con_derivs(z, lam, p)
        # decrease the barrier once its problem is solved well enough (monotone, as IPOPT)
        feas, compl = ca.norm_inf(g + s), s * lam
        err_mu = ca.fmax(ca.fmax(ca.norm_inf(grad + jg.T @ lam) - _STATIONARITY_FLOOR, feas), ca.norm_inf(compl - mu))
        mu = ca.if_else(err_mu <= 10 * mu, ca.fmax(settings.tol / 10, ca.fmin(0.2 * mu, mu**1.5)), mu)
        converged_duals = ca.logic_and(feas <= settings.tol, ca.mmax(compl) <= settings.tol)
        hess = hess + hess_g + jg.T @ ca.diag(lam / s) @ jg
        rhs = -(grad + jg.T @ ((mu + lam * (g + s)) / s))
    else:
        rhs = -grad
    dz, definite = solve_block_tridiagonal(
        hess + delta * ca.diag(ca.diag(jr.T @ jr)), rhs, problem.nodes, problem.n_theta
    )
    small_step = ca.logic_and(ca.logic_and(ca.norm_inf(dz) <= settings.step_tol, delta <= 1e-2), definite)
    done = ca.logic_and(small_step, converged_duals)
    if m:
        jdz = jg @ dz
        ds, dlam = -(g + s) - jdz, (mu + lam * (g + jdz)) / s
        tau = ca.fmax(0.99, 1 - mu)
        alpha_p, alpha_d = _step_to_boundary(s, ds, tau), _step_to_boundary(lam, dlam, tau)
        alpha = alpha_p
        z_t, s_t, lam_t = z + alpha * dz, s + alpha * ds, lam + alpha_d * dlam
        nu_t = ca.fmax(nu, 2 * ca.mmax(lam_t))
        logsum_t = ca.sum1(ca.log(s_t))
        r_t = res(z_t, p)
        barrier, barrier_t = f - mu * logsum, 0.5 * ca.dot(r_t, r_t) - mu * logsum_t
        theta, theta_t = ca.sum1(ca.fabs(g + s)), ca.sum1(ca.fabs(con(z_t, p) + s_t))
        merit, merit_t = barrier + nu_t * theta, barrier_t + nu_t * theta_t
    else:
        alpha = 1.0
        z_t, s_t, lam_t, nu_t, logsum_t = z + dz, s, lam, nu, logsum
        r_t = res(z_t, p)
        merit, merit_t = f, 0.5 * ca.dot(r_t, r_t)
    # Unconstrained: sufficient decrease (Armijo) against the quadratic model. Interior point: a
    # filter with the current point as its only entry: the step must lower the l1 merit, the
    # barrier objective or the infeasibility. A step whose predicted decrease is below the
    # merit's round-off cannot be judged by it and is taken.
    predicted = 0.5 * alpha * ca.dot(dz, rhs)  # > 0 for a descent step: rhs = -gradient
    roundoff = ca.fabs(predicted) <= 1e-13 * (1 + ca.fabs(merit))
    if m:
        tiny = 1e-12 * (1 + ca.fabs(merit))
        better = ca.logic_or(barrier_t <= barrier + tiny, theta_t <= (1 - 1e-5) * theta)
        decrease = ca.logic_or(ca.logic_or(merit_t <= merit + tiny, better), roundoff)
    else:
        decrease = ca.logic_or(merit_t <= merit - 1e-4 * predicted, roundoff)
    # Only a positive definite damped Hessian gives a descent step; else damp more (as IPOPT's
    # inertia correction), which keeps Newton away from saddles and far basins.
    accept = ca.logic_and(ca.logic_and(decrease, merit_t == merit_t), definite)
    taken = alpha * ca.norm_inf(dz)
    stepped = ca.if_else(
        accept,
        ca.vertcat(z_t, s_t, lam_t, mu, nu_t, ca.fmax(delta / 3, _DAMPING_MIN), logsum_t, taken),
        ca.vertcat(z, s, lam, mu, nu_t, ca.fmin(delta * 4, _DAMPING_MAX), logsum, last),
    )
    stepped = ca.if_else(done, v, stepped)
    if not m:  # or done after this step, which predicts the next one shorter than step_tol
        predicted_short = taken * taken <= settings.step_tol * last
        done = ca.logic_or(done, ca.logic_and(ca.logic_and(accept, delta <= 1e-2), predicted_short))
    step = ca.Function("coop_auv_step", [v, p], [ca.densify(stepped), done], _CSE)

    vf = ca.SX.sym("v", nz + 2 * m + 5)
    r_f = res(vf[:nz], p)
    outputs = [vf[:nz], max_g(vf[:nz], p), 0.5 * ca.dot(r_f, r_f)]
    finish = ca.Function("coop_auv_finish", [vf, p], [ca.densify(e) for e in outputs], _CSE)
    return IterationFunctions(init, step, finish)
