"""``coop-auv reproduce-paper`` and ``coop-auv sweep`` end to end on tiny runs, and their bad input."""

import json
import re

import numpy as np
import pytest

from agents.experiments import reproduce, sweep
from agents.experiments.reproduce import MASTER_RADIUS, MASTER_SPEED, CurvedMaster, paper_config
from coop_auv_env import dataset
from coop_auv_env.pipeline import SlavePipeline
from estimators import Motion, PosteriorCRLB, Ranges

KEYS = ("dr_rmse", "ekf_rmse", "mhe_rmse", "pcrlb_rmse", "mhe_over_pcrlb", "ekf_over_pcrlb")


def test_reproduce_paper_writes_figures_and_results(tmp_path, capsys):
    summary = reproduce.main(["--runs", "3", "--steps", "20", "--out", str(tmp_path)])
    results = json.loads((tmp_path / "results.json").read_text())
    for key in KEYS:
        assert np.isfinite(results[key]) and results[key] > 0, key
    # the same runs recorded again, their RMSE over the nodes after the first window (6) taken here
    data = dataset.record(paper_config(20), CurvedMaster(), episodes=3, seed=0)
    expected = {
        f"{k}_rmse": np.sqrt(((data.online(k) - data.truth)[:, 6:] ** 2).sum(-1).mean()) for k in ("dr", "ekf", "mhe")
    }
    expected["pcrlb_rmse"] = np.sqrt(np.mean(dataset.pcrlb(data)[:, 6:] ** 2))
    expected["mhe_over_pcrlb"] = expected["mhe_rmse"] / expected["pcrlb_rmse"]
    for key, value in expected.items():
        assert results[key] == summary[key] == pytest.approx(value, rel=1e-12), key
    assert results["runs"] == 3 and results["config"]["estimator"]["range_model"] == "squared"
    for figure in ("fig4_trajectories.png", "fig5_errors.png"):
        assert (tmp_path / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("dr", "ekf", "mhe"):
        assert np.isfinite(results[f"{name}_nees"]) and results[f"{name}_nees"] > 0
        assert results[f"{name}_nees_lo"] < 2.0 < results[f"{name}_nees_hi"]
        assert results[f"{name}_nees_samples"] == 3 * (20 + 1 - 6)  # runs x nodes k >= N (one slave)
    out = capsys.readouterr().out
    assert "√PCRLB" in out and "95 % band" in out


def test_paper_preset_filters_count_each_ping_once():
    """Oracle: a still slave hears exact pings from anchors all around it, with a prior at the truth
    and noise-free motion, so every linearization is at the truth and a filter that counts each ping
    once carries exactly its Fisher information, ``P_0^-1 + sum a a^T`` (the bound of the raw ranges).
    The paired model (eq. 4-5) reuses each ping at the next node and would hold about twice that
    (issue 12, item 8: overconfident filters, NEES 3.3 instead of 2, and an MHE worse than the EKF)."""
    config = paper_config(10)
    truth, prior_cov = np.array([[1000.0, 1000.0]]), np.array([900.0 * np.eye(2)])
    pipeline, bound = SlavePipeline(config), PosteriorCRLB(prior_cov)
    pipeline.reset(truth, prior_cov)
    still = Motion(np.zeros((1, 2)), np.zeros((1, 2, 2)))
    for k in range(8):
        anchor = truth + 600.0 * np.array([[np.cos(0.7 * k), np.sin(0.7 * k)]])
        slant = np.hypot(600.0, 30.0)
        ranges = Ranges(
            range=np.array([[slant]]),
            sigma=np.array([[config.acoustic.range_sigma]]),
            anchor=anchor[:, None],
            depth_difference=np.array([[30.0]]),
            offset=np.zeros((1, 1, 2)),
            mask=np.array([[True]]),
        )
        estimates = pipeline.step(still, ranges)
        bound.step(still, truth, ranges)
    np.testing.assert_allclose(np.linalg.inv(estimates.cov["ekf"][0]), bound.information[0], rtol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(estimates.cov["mhe"][0]), bound.information[0], rtol=1e-4)
    np.testing.assert_allclose(estimates.mean["mhe"], truth, atol=1e-6)


def test_the_curved_master_flies_its_circle():
    config = paper_config(40)
    data = dataset.record(config, CurvedMaster(), episodes=1)
    centre = np.array([1500.0, 1500.0])
    radius = np.linalg.norm(data.master_truth[0, :, 0] - centre, axis=-1)
    np.testing.assert_allclose(radius, MASTER_RADIUS, rtol=0.02)
    speed = np.linalg.norm(np.diff(data.master_truth[0, :, 0], axis=0), axis=-1) / config.decision_interval
    np.testing.assert_allclose(speed[1:], MASTER_SPEED, rtol=0.01)


def test_sweep_reports_every_cell_against_the_targets(tmp_path, capsys):
    sweep.main(["--runs", "1", "--steps", "8", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "sweep.json").read_text())["cells"]
    assert len(saved) == 16 and {c["prior"] for c in saved} == {5.0, 30.0}
    assert all(c["targets"] == sweep.targets(c) for c in saved)
    # the cell of a 30 m prior, 10 m ranges, a ping every 30 s and 30 % loss is reproduce-paper's run of it
    lossy = {"initial_sigma": 30.0, "range_sigma": 10.0, "slot_duration": 30.0, "decision_interval": 10.0}
    config = paper_config(8, **lossy, loss_near=0.3, loss_far=0.3)
    single = reproduce.summarize(dataset.record(config, CurvedMaster(), episodes=1, seed=0))
    grid = next(c for c in saved if (c["prior"], c["range_sigma"], c["ping"], c["loss"]) == (30.0, 10.0, 30.0, 0.3))
    assert grid["mhe_rmse"] == single["mhe_rmse"] and grid["ekf_rmse"] == single["ekf_rmse"]
    assert (tmp_path / "sweep.png").exists() and "| prior |" in (tmp_path / "sweep.md").read_text()
    for cell in saved:
        for name in ("dr", "ekf", "mhe"):
            assert np.isfinite(cell[f"{name}_nees"]) and cell[f"{name}_nees_lo"] < cell[f"{name}_nees_hi"]
    assert "MHE NEES" in (tmp_path / "sweep.md").read_text()
    assert "MHE/√PCRLB" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("cell", "verdict"),
    [
        ({"prior": 5.0, "mhe_over_pcrlb": 1.05, "mhe_over_ekf": 1.0}, "ok"),
        ({"prior": 5.0, "mhe_over_pcrlb": 1.2, "mhe_over_ekf": 0.1}, "MHE/√PCRLB 1.20 > 1.1"),
        ({"prior": 30.0, "mhe_over_pcrlb": 1.4, "mhe_over_ekf": 0.2}, "ok"),
        ({"prior": 30.0, "mhe_over_pcrlb": 1.4, "mhe_over_ekf": 0.9}, "MHE/EKF 0.90 > 0.25"),
        ({"prior": 30.0, "mhe_over_pcrlb": 1.6, "mhe_over_ekf": 0.9}, "MHE/√PCRLB 1.60 > 1.5; MHE/EKF 0.90 > 0.25"),
    ],
)
def test_sweep_targets_are_the_issues(cell, verdict):
    assert sweep.targets(cell) == verdict


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--runs", "0"], "--runs: must be >= 1, got 0"),
        (["--steps", "0"], r"--steps: must be in \[1, 1000000\], got 0"),
        (["--steps", "6"], r"--steps: must be > the MHE window \(6\)"),
        (["--set", "range_sigma=-1"], r"--set range_sigma: must be a number in \[0.0, 10000.0\]"),
        (["--set", "max_cycles=50"], "--set max_cycles: set by --steps"),
        (["--master", "greedy.zip"], "--master: 'greedy.zip': no SB3 model file"),
    ],
)
def test_bad_arguments_name_the_argument_and_the_allowed_range(argv, message, tmp_path, cli_error):
    for command in ("reproduce-paper", "sweep"):
        assert re.search(message, cli_error([command, "--out", str(tmp_path), *argv]))


def test_sweep_refuses_to_override_what_it_sweeps(tmp_path, cli_error):
    assert "--set range_sigma: the sweep sets it" in cli_error(
        ["sweep", "--out", str(tmp_path), "--set", "range_sigma=2"]
    )
