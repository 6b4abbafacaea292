"""The fast batched backend against the IPOPT reference on the same window problems."""

import casadi as ca
import numpy as np
import pytest
from conftest import requires_compiler

from estimators import Constraints, FastBackend, IpoptBackend
from estimators.interior_point import solve_block_tridiagonal
from estimators.synthetic import window_problems


def max_constraint(problem, z, p):
    g = ca.Function("g", list(problem.symbols), [problem.constraints]).map(len(z))
    return np.asarray(g(z.T, p.T)).max(axis=0)


def test_fast_equals_ipopt_with_inactive_bounds():
    wide = Constraints(area=(-1e5, 1e5, -1e5, 1e5), noise_bound=50.0, max_range=1e5)
    problem, guess, p, _ = window_problems(1, 24, 6, wide)
    fast, ref = FastBackend().solve(problem, guess, p), IpoptBackend().solve(problem, guess, p)
    assert fast.converged.all() and ref.converged.all()
    assert np.abs(fast.z - ref.z).max() < 1e-6


def active_constraints():
    _, _, _, truth = window_problems(2, 24, 6, Constraints())
    x_mid = float(np.median(truth[..., 0]))
    return {
        "area": Constraints(area=(-1e4, x_mid, -1e4, 1e4)),
        "noise_bound": Constraints(noise_bound=0.02),
        "max_range": Constraints(max_range=220.0),
    }


@pytest.mark.parametrize("kind", ["area", "noise_bound", "max_range"])
def test_fast_equals_ipopt_with_active_bounds_and_stays_feasible(kind):
    problem, guess, p, _ = window_problems(2, 24, 6, active_constraints()[kind])
    fast, ref = FastBackend().solve(problem, guess, p), IpoptBackend().solve(problem, guess, p)
    assert fast.converged.all() and ref.converged.all()
    g_fast, g_ref = max_constraint(problem, fast.z, p), max_constraint(problem, ref.z, p)
    assert (g_ref > -1e-3).mean() > 0.3, "the bounds should be active in many problems"
    assert g_fast.max() < 1e-6
    assert np.abs(fast.z - ref.z).max() < 1e-4


def test_all_bounds_together_fast_and_ipopt_agree_on_what_is_feasible():
    c = active_constraints()
    both = Constraints(area=c["area"].area, noise_bound=1.0, max_range=c["max_range"].max_range)
    problem, guess, p, _ = window_problems(2, 24, 6, both)
    fast, ref = FastBackend().solve(problem, guess, p), IpoptBackend().solve(problem, guess, p)
    np.testing.assert_array_equal(fast.converged, ref.converged)
    assert fast.converged.sum() >= 12
    ok = fast.converged
    assert max_constraint(problem, fast.z[ok], p[ok]).max() < 1e-6
    assert np.abs(fast.z[ok] - ref.z[ok]).max() < 1e-4


@requires_compiler
@pytest.mark.parametrize("constrained", [False, True])
def test_compiled_kernel_equals_casadi_virtual_machine(constrained):
    problem, guess, p, _ = window_problems(3, 8, 5, Constraints(area=(-1e4, 1e4, -1e4, 1e4), noise_bound=3.0))
    compiled, virtual = (
        FastBackend().kernel(problem, constrained),
        FastBackend(compile=False).kernel(problem, constrained),
    )
    assert compiled.compiled and not virtual.compiled
    for a, b in zip(compiled.run(guess, p, 60), virtual.run(guess, p, 60)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_block_tridiagonal_solve_equals_dense_solve(rng):
    n = 5
    a = rng.normal(size=(2 * n, 2 * n))
    band = np.abs(np.subtract.outer(np.arange(2 * n) // 2, np.arange(2 * n) // 2)) <= 1
    h = (a @ a.T + 2 * n * np.eye(2 * n)) * band
    h_sym, b_sym = ca.SX.sym("h", 2 * n, 2 * n), ca.SX.sym("b", 2 * n)
    x, definite = solve_block_tridiagonal(h_sym, b_sym, n)
    f = ca.Function("f", [h_sym, b_sym], [x, definite])
    b = rng.normal(size=2 * n)
    x_num, ok = f(h, b)
    np.testing.assert_allclose(np.asarray(x_num).ravel(), np.linalg.solve(h, b), rtol=1e-10)
    assert float(ok) == 1.0
    assert float(f(-h, b)[1]) == 0.0


def test_unconstrained_iterations_never_raise_the_cost():
    """The globalization: from a 30 m prior, every accepted Newton step lowers the cost."""
    from estimators.interior_point import SolverSettings, build_iteration

    problem, guess, p, _ = window_problems(3, 32, 6, Constraints())
    funcs = build_iteration(problem, False, SolverSettings())
    cost = ca.Function("f", list(problem.symbols), [0.5 * ca.sumsqr(problem.residuals)])
    for b in range(len(guess)):
        v = funcs.init(guess[b], p[b])
        previous = float(cost(guess[b], p[b]))
        for _ in range(20):
            v, _ = funcs.step(v, p[b])
            now = float(cost(np.asarray(v).ravel()[: problem.n_z], p[b]))
            assert now <= previous * (1 + 1e-12) + 1e-12
            previous = now
