"""Golden values of the headline figures at small seeds, with Monte Carlo tolerances.

``coop-auv reproduce-paper`` (the filters on the bound at the paper's noise; the MHE far below the
EKF with 1 m ranges and a circling master) and ``coop-auv evaluate`` of the scripted masters (a
moving master halves the error of a loitering one). Each golden value is the mean of its
statistic over disjoint seed blocks of the test's size (reproduce-paper: 12 blocks of 6 runs of
100 steps, seeds 0-71; evaluate: 8 blocks of 3 episodes of 60 steps, seeds 0-23; 2026-12-16 at
commit 8a1e856), and its tolerance 4 standard deviations of the statistic over those blocks: a
change of seeds or of the order of the random draws stays within it, the regression named beside
each entry does not. A statistic without spread (a deterministic one) gets 0.1 % instead.
"""

from __future__ import annotations

import pytest

from agents import evaluate
from agents.experiments import reproduce

#: statistic -> (golden value, tolerance); the comment: a regression it would catch
PAPER = {
    "pcrlb_rmse": (21.5295, 0.0033),  # the bound or the geometry it is taken along (sd 0.0008: the truths vary little)
    "ekf_over_pcrlb": (0.9645, 0.4056),  # an EKF 1.4x off the bound (the circling master's EKF is 25x)
    "mhe_over_pcrlb": (0.9696, 0.4566),  # an MHE 1.4x off the bound
    "mhe_over_ekf": (1.0043, 0.0828),  # the MHE 9 % worse or better than the EKF on the same noise
    "ekf_nees": (2.043, 1.2016),  # each ping counted twice (paired=True: NEES 3.3)
    "mhe_nees": (2.0505, 1.2232),
}
MHE_EARNS_ITS_COST = {
    "pcrlb_rmse": (4.7053, 0.98),  # the 1 m ranges' bound along the circle (closed loop: the path varies)
    "mhe_over_pcrlb": (0.9925, 0.4337),  # an MHE 1.4x off the bound
    "mhe_over_ekf": (0.0684, 0.2693),  # an MHE that no longer relinearizes past the EKF (ratio 0.34 or more)
}


def assert_golden(figures: dict[str, float], golden: dict[str, tuple[float, float]]) -> None:
    off = {k: (figures[k], value, tol) for k, (value, tol) in golden.items() if not abs(figures[k] - value) <= tol}
    assert not off, f"outside golden value ± tolerance: {off}"


@pytest.mark.parametrize(
    ("argv", "golden"),
    [([], PAPER), (["--master", "circle", "--set", "range_sigma=1.0"], MHE_EARNS_ITS_COST)],
    ids=["paper", "mhe_earns_its_cost"],
)
def test_reproduce_paper_headline_figures(tmp_path, argv, golden):
    summary = reproduce.main(["--runs", "6", "--steps", "100", "--out", str(tmp_path), *argv])
    assert_golden(summary, golden)


SCRIPTED = {
    ("greedy", "mhe_rmse"): (5.1328, 3.5828),  # the greedy planner loitering (stationary: 11.5 m)
    ("stationary", "mhe_rmse"): (11.5325, 7.5964),
    ("greedy", "mhe_over_stationary"): (0.451, 0.3163),  # a moving master no longer halving the error
    ("greedy", "mhe_over_ekf"): (0.9926, 0.0643),  # the MHE 7 % off the EKF
    ("stationary", "mhe_over_ekf"): (1.0091, 0.0531),
    ("greedy", "mhe_nees"): (1.7633, 1.12),  # an overconfident MHE
    ("greedy", "contact_fraction"): (0.7951, 0.0753),  # the channel's losses or range changed
    ("stationary", "contact_fraction"): (0.8104, 0.0713),
    ("greedy", "distance_travelled"): (2205.0095, 39.5702),  # the planner's or the kinematics' speeds
    ("stationary", "distance_travelled"): (415.3496, 0.4153),  # deterministic: loitering at minimum speed
}


def test_evaluate_scripted_masters_headline_figures():
    summary = evaluate.main(["--policies", "stationary,greedy", "--episodes", "3", "--set", "max_cycles=60"])
    for s in summary.values():
        s["mhe_over_ekf"] = s["mhe_rmse"] / s["ekf_rmse"]
        s["mhe_over_stationary"] = s["mhe_rmse"] / summary["stationary"]["mhe_rmse"]
    figures = {(policy, key): s[key] for policy, s in summary.items() for key in s}
    assert_golden(figures, SCRIPTED)
