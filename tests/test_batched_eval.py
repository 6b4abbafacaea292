"""``coop-auv evaluate --engine batched``: an SB3 model's episodes side by side on the batched core
are the serial runner's episodes (same seeds, same records, the ping geometry and bound among
them), for frame-stacked and sets models.
The network's batched float32 rounding moves actions in their last bits, and the filters carry
that on: after 12 steps the masters' tracks differed by up to 0.09 mm and the estimates' errors by
0.19 mm, so the records agree to 1 mm and 1e-3 relative (other seeds differ by metres)."""

import numpy as np
import pytest

from agents import diagnostics, evaluate, train
from agents.batched_eval import batched_episodes, batched_runner
from agents.episodes import run_episode, serial_runner
from agents.policies import make_policy
from agents.sb3_policy import SB3Policy
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv

CYCLES = 12
TOLERANCE = {"rtol": 1e-3, "atol": 1e-3}  #: 1 mm, 1e-3 relative


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A tiny frame-stacked sets model (two masters' copies each keep their own frames)."""
    out = tmp_path_factory.mktemp("batched")
    argv = ["--policy", "sets", "--max-slaves", "4", "--frame-stack", "2", "--timesteps", "256", "--n-envs", "2"]
    argv += ["--n-steps", "64", "--batch-size", "64", "--eval-freq", "100000", "--checkpoint-freq", "100000"]
    return train.train([*argv, "--no-progress", "--out", str(out), "--set", f"max_cycles={CYCLES}"])


@pytest.mark.parametrize("counts", [{"n_slaves": 3}, {"n_slaves": 2, "n_masters": 2}])
def test_batched_episodes_are_the_serial_episodes(model, counts):
    config = make_config(max_cycles=CYCLES, **counts)
    seeds = [5, 6, 7]
    batched = batched_episodes(config, SB3Policy(model), seeds)
    env = CoopAUVEnv(config=config)
    for seed, episode in zip(seeds, batched, strict=True):
        serial = run_episode(env, SB3Policy(model), seed)
        assert {f"diagnostics.{name}" for name in diagnostics.STORED[2:]} <= serial.arrays().keys()
        for name, value in serial.arrays().items():
            np.testing.assert_allclose(episode.arrays()[name], value, **TOLERANCE, err_msg=name)


def test_the_batched_runner_keeps_the_jobs_order_and_runs_scripted_policies_serially(model):
    config = make_config(max_cycles=CYCLES)
    policies = {"sb3": SB3Policy(model), "stationary": make_policy("stationary")}
    jobs = [("sb3", 0), ("sb3", 1), ("stationary", 0), ("sb3", 2)]
    episodes = list(batched_runner(config, policies)(jobs))
    serial = list(serial_runner(config, policies)(jobs))
    for got, want in zip(episodes, serial, strict=True):
        np.testing.assert_allclose(got.errors["mhe"], want.errors["mhe"], **TOLERANCE)
    assert not np.allclose(episodes[0].errors["mhe"], episodes[1].errors["mhe"])  # other seeds, other episodes


def test_evaluate_engine_batched_gives_the_serial_summary(model):
    argv = ["--policies", f"stationary,{model}", "--episodes", "2", "--set", f"max_cycles={CYCLES}"]
    serial = evaluate.main(argv)
    batched = evaluate.main([*argv, "--engine", "batched"])
    for label, row in serial.items():
        for key, value in row.items():
            assert batched[label][key] == pytest.approx(value, rel=TOLERANCE["rtol"], abs=TOLERANCE["atol"]), (
                label,
                key,
            )
