"""``examples/cleanrl_ppo.py`` leaves out of its update the rows whose observation ended an
episode: under next-step autoreset those, and only those, are the steps that only reset."""

import runpy
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "cleanrl_ppo.py"


def test_the_rows_left_out_are_the_reset_only_steps():
    script = runpy.run_path(str(SCRIPT))
    envs = script["make_env"](script["Args"](num_envs=2, max_cycles=3))
    envs.reset(seed=0)
    done, left_out, rewards = np.zeros(2, bool), [], []
    for _ in range(8):
        left_out.append(done)  # the script's dones[step] == 1
        _, reward, terminated, truncated, _ = envs.step(np.full((2, 2), 0.5, np.float32))
        rewards.append(reward)
        done = terminated | truncated
    left_out, rewards = np.array(left_out), np.array(rewards)
    np.testing.assert_array_equal(left_out[:, 0], [0, 0, 0, 1, 0, 0, 0, 1])  # every max_cycles + 1-th step
    assert (rewards[left_out] == 0).all() and (rewards[~left_out] != 0).all()
