"""Train the master with TorchRL's PPO through its PettingZoo wrapper (IPPO, as TorchRL's multi-agent tutorial).

    pip install -e ".[torchrl]"
    python examples/train_torchrl.py [--iterations 20] [--frames-per-batch 1000] [--max-cycles 200]

``info_format="flat"`` gives infos TorchRL can put in its specs. The wrapper groups the agents by
name: the ``master`` group learns, the ``slave`` group flies its missions (zero action). The
master's observation is scaled as for SB3 (:meth:`coop_auv_env.observations.MASTER.scale`).
"""

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import Compose, ObservationNorm, PettingZooWrapper, RewardSum, TransformedEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from coop_auv_env import coop_auv_v0, make_config
from coop_auv_env.observations import MASTER as OBSERVATIONS

MASTER = "master"
OBSERVATION, ACTION, REWARD = (MASTER, "observation"), (MASTER, "action"), (MASTER, "reward")


def make_env(max_cycles: int, seed: int) -> TransformedEnv:
    """The wrapped parallel env, the master's observation scaled, its episode return summed."""
    config = make_config("realistic", max_cycles=max_cycles)
    base = PettingZooWrapper(
        env=coop_auv_v0.parallel_env(config=config, info_format="flat"), return_state=True, seed=seed
    )
    centre, width = (torch.as_tensor(v) for v in OBSERVATIONS.scale(config))
    scale = ObservationNorm(loc=-centre / width, scale=1 / width, in_keys=[OBSERVATION])  # (obs - centre) / width
    return TransformedEnv(base, Compose(scale, RewardSum(in_keys=[REWARD], out_keys=[(MASTER, "episode_reward")])))


def mlp(env: TransformedEnv, outputs: int) -> MultiAgentMLP:
    """A decentralised MLP shared by the masters."""
    n_agents, n_inputs = env.observation_spec[OBSERVATION].shape
    return MultiAgentMLP(n_inputs, outputs, n_agents, centralised=False, share_params=True, depth=2, num_cells=64)


def make_actor(env: TransformedEnv) -> ProbabilisticActor:
    """The masters' tanh-Gaussian policy."""
    spec = env.full_action_spec[ACTION]
    net = nn.Sequential(mlp(env, 2 * spec.shape[-1]), NormalParamExtractor())
    module = TensorDictModule(net, in_keys=[OBSERVATION], out_keys=[(MASTER, "loc"), (MASTER, "scale")])
    return ProbabilisticActor(
        module,
        spec=spec,
        in_keys=[(MASTER, "loc"), (MASTER, "scale")],
        out_keys=[ACTION],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True,
        log_prob_key=(MASTER, "action_log_prob"),
    )


def slaves_on_mission(env: TransformedEnv) -> TensorDictModule:
    """The slaves' zero action: they follow their missions."""
    shape = env.full_action_spec["slave", "action"].shape
    keys = {"in_keys": [("slave", "observation")], "out_keys": [("slave", "action")]}
    return TensorDictModule(lambda obs: obs.new_zeros(obs.shape[:-2] + shape), **keys)


def make_loss(env: TransformedEnv, actor: ProbabilisticActor) -> ClipPPOLoss:
    critic = TensorDictModule(mlp(env, 1), in_keys=[OBSERVATION], out_keys=[(MASTER, "state_value")])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=False)
    loss.set_keys(
        reward=REWARD,
        action=ACTION,
        sample_log_prob=(MASTER, "action_log_prob"),
        value=(MASTER, "state_value"),
        done=(MASTER, "done"),
        terminated=(MASTER, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    return loss


def train(loss: ClipPPOLoss, collector: Collector, frames_per_batch: int, epochs: int) -> list[float]:
    """PPO epochs of minibatches on each batch collected; the mean finished-episode return of each."""
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    storage, minibatch = LazyTensorStorage(frames_per_batch), frames_per_batch // 4
    buffer = ReplayBuffer(storage=storage, sampler=SamplerWithoutReplacement(), batch_size=minibatch)
    returns = []
    for data in collector:
        with torch.no_grad():  # GAE advantages and value targets with the current critic
            loss.value_estimator(
                data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        buffer.extend(data.reshape(-1))
        for _ in range(epochs * 4):
            terms = loss(buffer.sample())
            total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
            optimizer.zero_grad()
            total.backward()
            nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optimizer.step()
        done = data["next", MASTER, "done"]
        returns.append(data["next", MASTER, "episode_reward"][done].mean().item() if done.any() else float("nan"))
        print(f"iteration {len(returns)}: mean episode return {returns[-1]:.2f}")
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--frames-per-batch", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--max-cycles", type=int, default=200, help="steps per episode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    env = make_env(args.max_cycles, args.seed)
    actor = make_actor(env)
    policy = TensorDictSequential(actor, slaves_on_mission(env))
    collector = Collector(
        env, policy, frames_per_batch=args.frames_per_batch, total_frames=args.frames_per_batch * args.iterations
    )
    train(make_loss(env, actor), collector, args.frames_per_batch, args.epochs)
    collector.shutdown()


if __name__ == "__main__":
    main()
