"""One master policy for any number of slaves: padded slave slots, the deep-sets extractor, envs of
several vehicle counts stepped as one, and ``train --policy sets`` flying an env of another size."""

import json
import warnings

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecFrameStack

from agents.episodes import run_episode
from agents.extractors import SlaveSetExtractor, sets_policy_kwargs
from agents.sb3_policy import SB3Policy
from agents.slots import BLOCK, OWN, pad, padded_size, slot_space, split
from agents.train import train
from agents.vec_env import MasterVecEnv, MixedMasterVecEnv
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.observations import MASTER

FAST = ["--no-progress", "--eval-freq", "100000", "--checkpoint-freq", "100000"]


def observations(rng, n_slaves: int, batch: tuple[int, ...] = (5,)) -> np.ndarray:
    return rng.normal(size=(*batch, MASTER.size(n_slaves=n_slaves))).astype(np.float32)


@pytest.mark.parametrize("n_slaves", [0, 1, 3, 6])
def test_padding_then_splitting_gives_back_the_blocks(n_slaves, rng):
    obs = observations(rng, n_slaves, (2, 3))
    padded = pad(obs, 6)
    assert padded.shape == (2, 3, padded_size(6))
    own, slots, mask = split(padded, 6)
    assert own.shape == (2, 3, 1, OWN) and slots.shape == (2, 3, 6, 1, BLOCK) and mask.shape == (2, 3, 6)
    np.testing.assert_array_equal(own[..., 0, :], obs[..., :OWN])
    np.testing.assert_array_equal(slots[..., :n_slaves, 0, :], obs[..., OWN:].reshape(2, 3, n_slaves, BLOCK))
    assert not slots[..., n_slaves:, :, :].any()
    np.testing.assert_array_equal(mask, np.broadcast_to(np.arange(6) < n_slaves, (2, 3, 6)))


def test_splitting_frame_stacks_gives_each_slot_its_history_and_the_newest_flags(rng):
    frames = [pad(observations(rng, 2), 4) for _ in range(2)]
    frames.insert(0, np.zeros_like(frames[0]))  # before the episode's first observation, as VecFrameStack
    own, slots, mask = split(torch.as_tensor(np.concatenate(frames, -1)), 4)
    for k, frame in enumerate(frames):
        own_k, slots_k, _ = split(frame, 4)
        np.testing.assert_array_equal(own[:, k], own_k[:, 0])
        np.testing.assert_array_equal(slots[:, :, k], slots_k[:, :, 0])
    np.testing.assert_array_equal(mask, split(frames[-1], 4)[2])


def test_bad_slot_arguments_name_the_argument_and_range(rng):
    with pytest.raises(ValueError, match=r"n_slaves: must be in 0..max_slaves = 0..2, got 3"):
        pad(observations(rng, 3), 2)
    with pytest.raises(ValueError, match="max_slaves: must be >= 1, got 0"):
        slot_space(0)
    with pytest.raises(ValueError, match="is not 8 \\+ 8 per slave"):
        pad(np.zeros(OWN + BLOCK + 1), 4)
    with pytest.raises(ValueError, match="not a whole number of padded frames"):
        SlaveSetExtractor(slot_space(4), max_slaves=3)
    with pytest.raises(ValueError, match=r"n_slaves: must be in 0..max_slaves = 0..2, got 3"):
        MasterVecEnv(make_config(n_slaves=3), 1, max_slaves=2)


def features(extractor: SlaveSetExtractor, padded: np.ndarray) -> torch.Tensor:
    with torch.no_grad():
        return extractor(torch.as_tensor(padded))


def test_the_extractor_ignores_the_order_of_present_slaves_and_absent_slots(rng):
    torch.manual_seed(0)
    extractor = SlaveSetExtractor(slot_space(6), max_slaves=6)
    padded = pad(observations(rng, 4), 6)
    base = features(extractor, padded)
    blocks = padded[:, OWN : OWN + 4 * BLOCK].reshape(-1, 4, BLOCK)
    permuted = padded.copy()
    permuted[:, OWN : OWN + 4 * BLOCK] = blocks[:, [2, 0, 3, 1]].reshape(-1, 4 * BLOCK)
    torch.testing.assert_close(features(extractor, permuted), base, atol=1e-6, rtol=0)
    garbage = padded.copy()
    garbage[:, OWN + 4 * BLOCK : OWN + 6 * BLOCK] = rng.normal(0, 100, (len(padded), 2 * BLOCK))
    assert torch.equal(features(extractor, garbage), base)
    moved = padded.copy()
    moved[:, OWN + BLOCK : OWN + 2 * BLOCK] += 1.0  # slave 1 reports elsewhere
    assert (features(extractor, moved) - base).abs().max(-1).values.min() > 1e-4  # every row changes
    assert torch.isfinite(features(extractor, pad(observations(rng, 0), 6))).all()  # no slave heard of


def test_with_frame_stacks_a_slot_is_its_whole_history(rng):
    torch.manual_seed(0)
    extractor = SlaveSetExtractor(slot_space(5, frames=3), max_slaves=5)
    frames = [pad(observations(rng, 3), 5) for _ in range(3)]
    base = features(extractor, np.concatenate(frames, -1))

    def swapped(frame: np.ndarray) -> np.ndarray:  # slaves 0 and 2 exchange their slots
        out = frame.copy()
        out[:, OWN : OWN + BLOCK], out[:, OWN + 2 * BLOCK : OWN + 3 * BLOCK] = (
            frame[:, OWN + 2 * BLOCK : OWN + 3 * BLOCK],
            frame[:, OWN : OWN + BLOCK],
        )
        return out

    consistent = np.concatenate([swapped(f) for f in frames], -1)
    torch.testing.assert_close(features(extractor, consistent), base, atol=1e-6, rtol=0)
    newest_only = np.concatenate([*frames[:2], swapped(frames[2])], -1)  # histories mixed up between slaves
    assert (features(extractor, newest_only) - base).abs().max() > 1e-4


def rollout(env, seed: int, actions: np.ndarray) -> list[tuple]:
    """``(obs,)`` after ``seed(seed)`` and a reset, then each step's ``(obs, rewards, dones, infos)``."""
    env.seed(seed)
    return [(env.reset(),)] + [env.step(a) for a in actions]


def assert_same_steps(steps: list[tuple], expected: list[tuple]) -> None:
    for step, other in zip(steps, expected, strict=True):
        for got, want in zip(step[:3], other[:3]):
            np.testing.assert_array_equal(got, want)
        for info, other_info in zip(*(s[3:] for s in (step, other))):
            for a, b in zip(info, other_info, strict=True):
                a, b = dict(a), dict(b)
                assert a.keys() == b.keys()
                np.testing.assert_array_equal(a.pop("terminal_observation", 0), b.pop("terminal_observation", 0))
                assert a == b


def test_mixed_vec_env_is_seeded_and_runs_each_part_as_a_lone_padded_env():
    one, two = make_config(max_cycles=4, n_slaves=1), make_config(max_cycles=4, n_slaves=3, n_masters=2)
    parts, actions = [(one, 2), (two, 1)], np.random.default_rng(1).uniform(-1, 1, (7, 4, 2))
    mixed = rollout(MixedMasterVecEnv(parts, 4), 7, actions)
    assert_same_steps(rollout(MixedMasterVecEnv(parts, 4), 7, actions), mixed)
    assert [bool(s[2].all()) for s in mixed[1:]] == [False, False, False, True, False, False, False]
    assert "terminal_observation" in mixed[4][3][3]
    # slots 0-1: the two envs of `one`, seeded 7 and 8; slots 2-3: the masters of the env of `two`, seeded 9
    for lone, seed, slots in ((MasterVecEnv(one, 2, 4), 7, slice(0, 2)), (MasterVecEnv(two, 1, 4), 9, slice(2, 4))):
        part = [tuple(x[slots] for x in step) for step in mixed]
        assert_same_steps(rollout(lone, seed, actions[:, slots]), part)
    with pytest.raises(ValueError, match="must share max_cycles"):
        MixedMasterVecEnv([(one, 1), (make_config(max_cycles=5), 1)])
    with pytest.raises(ValueError, match="give max_slaves to pad them"):
        MixedMasterVecEnv(parts)


def test_a_sets_model_trained_on_1_and_3_slaves_flies_5(tmp_path):
    out = tmp_path / "sets"
    argv = ["--policy", "sets", "--max-slaves", "6", "--slave-counts", "1,3"]
    argv += ["--frame-stack", "2", "--timesteps", "512", "--n-envs", "4", "--n-steps", "64", "--batch-size", "64"]
    model = train([*argv, "--set", "max_cycles=30", *FAST, "--out", str(out)])
    run = json.loads((out / "run.json").read_text())
    assert (run["policy"], run["max_slaves"], run["slave_counts"], run["master_counts"]) == ("sets", 6, [1, 3], [1])
    policy = SB3Policy(model)
    config = make_config("realistic", n_slaves=5, max_cycles=6)
    with pytest.warns(UserWarning, match="another configuration than trained on"):
        episode = run_episode(CoopAUVEnv(config=config), policy, seed=3)
    assert episode.errors["mhe"].shape == (6, 5) and np.isfinite(episode.errors["mhe"]).all()
    # it sees what a padded, frame-stacked MasterVecEnv would have given it in training
    stacked = VecFrameStack(MasterVecEnv(config, 1, max_slaves=6), 2)
    stacked.seed(5)
    training_view = stacked.reset()
    env = CoopAUVEnv(config=config)
    observations, _ = env.reset(seed=5)
    with pytest.warns(UserWarning, match="another configuration"):
        policy.reset(config, 5)
    for _ in range(3):
        action = policy.act(observations["master_0"])
        np.testing.assert_array_equal(policy.frames.ravel(), training_view[0])
        training_view, *_ = stacked.step(action[None])
        observations = env.step({"master_0": action})[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy.reset(make_config(n_slaves=1, max_cycles=30), 0)  # a configuration trained on: no warning
    with pytest.raises(ValueError, match="flies at most 6 slaves"):
        policy.reset(make_config(n_slaves=7), 0)
    run["finished"] = False  # as if interrupted: a continued run must keep its vehicle counts
    (out / "run.json").write_text(json.dumps(run))
    with pytest.raises(ValueError, match="trained with other slave_counts"):
        train([*argv, "--slave-counts", "1,4", "--set", "max_cycles=30", *FAST, "--out", str(out), "--resume"])


def test_an_mlp_model_still_flies_only_its_slave_count_and_a_sets_model_is_known_by_its_extractor(tmp_path):
    config = make_config(max_cycles=5)
    PPO("MlpPolicy", MasterVecEnv(config, 1), n_steps=8, batch_size=8).save(tmp_path / "mlp.zip")
    with pytest.raises(ValueError, match="trained on 32 observations, this env has 48"):
        SB3Policy(tmp_path / "mlp.zip").reset(make_config(n_slaves=5))
    sets = PPO("MlpPolicy", MasterVecEnv(config, 1, 4), n_steps=8, batch_size=8, policy_kwargs=sets_policy_kwargs(4))
    sets.save(tmp_path / "sets.zip")  # no run.json beside it
    policy = SB3Policy(tmp_path / "sets.zip")
    policy.reset(make_config(n_slaves=2))
    assert policy.max_slaves == 4 and policy.act(np.zeros(MASTER.size(n_slaves=2), np.float32)).shape == (2,)


def test_a_model_trained_on_two_mission_patterns_knows_both(tmp_path):
    out = tmp_path / "patterns"
    argv = ["--patterns", "curved,lawnmower", "--timesteps", "256", "--n-envs", "4", "--n-steps", "64"]
    model = train([*argv, "--batch-size", "64", "--set", "max_cycles=20", *FAST, "--out", str(out)])
    run = json.loads((out / "run.json").read_text())
    assert run["patterns"] == ["curved", "lawnmower"]
    policy = SB3Policy(model)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for pattern in ("lawnmower", "curved"):
            policy.reset(make_config(pattern=pattern, max_cycles=20), 0)
    with pytest.warns(UserWarning, match="another configuration than trained on"):
        policy.reset(make_config(pattern="curved", max_cycles=21), 0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--patterns", "curved,spiral"],
            "--patterns: must be among lawnmower, curved separated by commas, got 'spiral'",
        ),
        (["--patterns", "curved,lawnmower", "--n-envs", "1"], "--n-envs: must be >= the 2 combinations"),
        (["--max-slaves", "0"], "--max-slaves: must be >= 1, got 0"),
        (["--policy", "sets", "--slave-counts", "1,9"], "--slave-counts: must be in 1..8 (--max-slaves), got [1, 9]"),
        (["--policy", "sets", "--slave-counts", "1,x"], "--slave-counts: expected integers >= 1 separated by commas"),
        (["--policy", "sets", "--master-counts", "0,2"], "--master-counts: counts must be >= 1, got 0"),
        (["--policy", "sets", "--master-counts", "1,17"], "--slave-counts/--master-counts: n_masters: must be"),
        (["--slave-counts", "1,3"], "--slave-counts: an mlp policy flies only the config's n_slaves = 3"),
        (["--policy", "sets", "--max-slaves", "2"], "--max-slaves: must be >= the config's n_slaves 3, got 2"),
        (["--policy", "sets", "--slave-counts", "1,2", "--n-envs", "1"], "--n-envs: must be >= the 2 combinations"),
    ],
)
def test_bad_vehicle_count_options_are_one_line_errors(argv, message, cli_error, tmp_path):
    line = cli_error(["train", *argv, "--out", str(tmp_path / "run")])
    assert message in line and not (tmp_path / "run").exists()
