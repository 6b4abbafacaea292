"""Synthetic range-only scenarios on recorded-style arrays: for tests, benchmarks, offline studies.

Slaves drive curved paths at constant speed; one master circles them and pings every node. The
noise is drawn with exactly the standard deviations the estimators are told, so the scenario is
the estimators' own model (eq. 1-3, 5) and its statistics can be checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators.biases import NO_BIASES, BiasModel
from estimators.constraints import Constraints
from estimators.dead_reckoning import DeadReckoning
from estimators.ekf import ExtendedKalmanFilter, augmented_prior
from estimators.measurements import Motion, Ranges
from estimators.mhe import MovingHorizonEstimator
from estimators.models import dvl_motion
from estimators.problem import WindowData, WindowProblem


@dataclass(frozen=True)
class Scenario:
    """``B`` independent slaves over ``K`` steps.

    Attributes:
        truth: ``(B, K + 1, 2)`` m, true positions at the nodes.
        motions: ``K`` measured motions (DVL + compass).
        ranges: ``K`` range sets, one slot each (node 0 has none).
        prior_mean, prior_cov: ``(B, 2)``, ``(B, 2, 2)`` the prior of node 0.
    """

    truth: np.ndarray
    motions: list[Motion]
    ranges: list[Ranges]
    prior_mean: np.ndarray
    prior_cov: np.ndarray


def simulate(
    rng: np.random.Generator,
    batch: int,
    steps: int,
    *,
    dt: float = 1.0,
    speed: float = 2.0,
    sigma_speed: float = 0.5 * 1852 / 3600,
    sigma_heading: float = np.deg2rad(0.3),
    sigma_range: float = 10.0,
    prior_sigma: float = 30.0,
    master_radius: float = 300.0,
    turn_rate: float = np.deg2rad(0.5),
    depth_difference: float = 20.0,
) -> Scenario:
    """Draw a scenario with the paper's noise levels by default (sigma_v = 0.5 kn, 0.3 deg, 10 m).

    The master circles each slave's start at ``master_radius`` with period ``~ 2 pi r / (3
    speed)``; slaves turn at ``turn_rate`` (curved paths, section IV).
    """
    heading = rng.uniform(-np.pi, np.pi, batch)
    position = rng.uniform(-1000.0, 1000.0, (batch, 2))
    centre = position.copy()
    phase = rng.uniform(-np.pi, np.pi, batch)
    truth, motions, ranges = [position.copy()], [], []
    for k in range(steps):
        true_speed = np.full(batch, speed)
        position = position + dt * true_speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        measured_speed = true_speed + rng.normal(0.0, sigma_speed, batch)
        measured_heading = heading + rng.normal(0.0, sigma_heading, batch)
        motions.append(dvl_motion(measured_speed, measured_heading, dt, sigma_speed, sigma_heading))
        heading = heading + turn_rate * dt
        angle = phase + 3 * speed * (k + 1) * dt / master_radius
        anchor = centre + master_radius * np.stack([np.cos(angle), np.sin(angle)], -1) + (position - centre) * 0.9
        slant = np.sqrt(((position - anchor) ** 2).sum(-1) + depth_difference**2)
        ranges.append(
            Ranges(
                range=(slant + rng.normal(0.0, sigma_range, batch))[:, None],
                sigma=np.full((batch, 1), sigma_range),
                anchor=anchor[:, None, :],
                depth_difference=np.full((batch, 1), depth_difference),
                offset=np.zeros((batch, 1, 2)),
                mask=np.ones((batch, 1), dtype=bool),
            )
        )
        truth.append(position.copy())
    prior_cov = np.broadcast_to(prior_sigma**2 * np.eye(2), (batch, 2, 2)).copy()
    prior_mean = truth[0] + rng.normal(0.0, prior_sigma, (batch, 2))
    return Scenario(np.stack(truth, 1), motions, ranges, prior_mean, prior_cov)


def window_problems(
    seed: int,
    batch: int,
    nodes: int,
    constraints: Constraints,
    sigma_range: float = 2.0,
    biases: BiasModel = NO_BIASES,
) -> tuple[WindowProblem, np.ndarray, np.ndarray, np.ndarray]:
    """Random MHE windows of ``nodes`` nodes: a 30 m prior, curved paths, one master 250 m off;
    with ``biases``, their parameters estimated too (prior ``N(0, biases.prior_cov())``, true 0).

    Returns ``(problem, guess (B, 2n + P), params (B, n_p), truth (B, n, 2))``; the guess is dead
    reckoning from the prior mean, the parameters at 0.
    """
    sc = simulate(np.random.default_rng(seed), batch, nodes - 1, sigma_range=sigma_range, master_radius=250.0)
    empty = sc.ranges[0].with_mask(np.zeros((batch, 1), bool))
    arrival = augmented_prior(sc.prior_mean, sc.prior_cov, biases)
    data = WindowData(*arrival, sc.motions, [empty] + sc.ranges)
    problem = WindowProblem(nodes, 1, False, "range", constraints.kinds, biases.names)
    steps = np.stack([np.zeros((batch, 2))] + [m.displacement for m in sc.motions], 1)
    guess = (sc.prior_mean[:, None] + np.cumsum(steps, 1)).reshape(batch, -1)
    guess = np.concatenate([guess, np.zeros((batch, biases.size))], 1)
    return problem, guess, problem.pack(data, constraints, 1e-6), sc.truth


def estimation_errors(scenario: Scenario, **mhe_options) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Run DR, EKF and MHE (``mhe_options`` go to :class:`MovingHorizonEstimator`) over the
    scenario; per estimator its ``(K, B, 2)`` position errors (estimate minus truth) in metres and
    the ``(K, B, 2, 2)`` covariances it reported with them."""
    sc = scenario
    estimators = {
        "dr": DeadReckoning(sc.prior_mean, sc.prior_cov),
        "ekf": ExtendedKalmanFilter(sc.prior_mean, sc.prior_cov),
        "mhe": MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, **mhe_options),
    }
    errors, covariances = {name: [] for name in estimators}, {name: [] for name in estimators}
    for k, (motion, ranges) in enumerate(zip(sc.motions, sc.ranges)):
        for name, estimator in estimators.items():
            estimate = estimator.step(motion) if name == "dr" else estimator.step(motion, ranges)
            errors[name].append(estimate - sc.truth[:, k + 1])
            covariances[name].append(estimator.cov.copy())
    return {name: (np.array(errors[name]), np.array(covariances[name])) for name in estimators}


def position_errors(scenario: Scenario, **mhe_options) -> dict[str, np.ndarray]:
    """Each estimator's ``(K, B)`` horizontal position errors in metres (:func:`estimation_errors`)."""
    return {name: np.linalg.norm(e, axis=-1) for name, (e, _) in estimation_errors(scenario, **mhe_options).items()}
