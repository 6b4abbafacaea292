"""TorchRL's ``PettingZooWrapper`` on the flat infos: its spec checks pass and a rollout runs; the
nested default infos are what it cannot take."""

import pytest

pytest.importorskip("torchrl", reason="TorchRL is the optional torchrl extra: pip install -e '.[torchrl]'")

from torchrl.envs import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from coop_auv_env import coop_auv_v0  # noqa: E402


def wrapped(**kwargs) -> PettingZooWrapper:
    return PettingZooWrapper(env=coop_auv_v0.parallel_env(max_cycles=4, n_slaves=2, **kwargs), return_state=True)


def test_specs_check_and_a_rollout_runs():
    env = wrapped(info_format="flat")
    assert env.group_map == {"master": ["master_0"], "slave": ["slave_0", "slave_1"]}
    check_env_specs(env, seed=0)
    rollout = env.rollout(6, break_when_any_done=False)  # past the end: TorchRL resets
    assert rollout["next", "slave", "info", "covariances"].shape == (6, 2, 3, 2, 2)
    assert rollout["next", "state"].shape == (6, *env.state_space.shape)
    assert rollout["next", "done"][3] and set(env.rich_infos) == {"master_0", "slave_0", "slave_1"}


def test_the_nested_infos_are_what_torchrl_cannot_take():
    with pytest.raises(RuntimeError, match="infer dtype of dict"):
        wrapped()
