"""Single-file PPO on the master in CleanRL's style (``ppo_continuous_action.py``), on Gymnasium's vector API.

    python examples/cleanrl_ppo.py [--total-timesteps 200000] [--num-envs 16] [--max-cycles 200]

``gymnasium.make_vec("coop_auv/Master-v0", vectorization_mode="vector_entry_point")`` is the
batched master env (registered by ``import agents``), wrapped as CleanRL does with Gymnasium's
vector wrappers. One change to CleanRL's loop: Gymnasium 1.x vector envs reset on the step after
an episode ends (next-step autoreset); that step's transition is no experience and is left out
of the update.
"""

import argparse
import dataclasses
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions.normal import Normal

import agents  # noqa: F401  (registers coop_auv/Master-v0)


@dataclass
class Args:
    seed: int = 0
    total_timesteps: int = 200_000
    learning_rate: float = 3e-4
    num_envs: int = 16
    num_steps: int = 256  # steps per env per rollout
    max_cycles: int = 200  # steps per episode
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 32
    update_epochs: int = 10
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(Args):
        flag = "--" + field.name.replace("_", "-")
        if field.type is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=field.default)
        else:
            parser.add_argument(flag, type=field.type, default=field.default)
    return Args(**vars(parser.parse_args()))


def make_env(args: Args) -> gym.vector.VectorEnv:
    envs = gym.make_vec(
        "coop_auv/Master-v0", args.num_envs, vectorization_mode="vector_entry_point", max_cycles=args.max_cycles
    )
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs = gym.wrappers.vector.ClipAction(envs)
    envs = gym.wrappers.vector.NormalizeObservation(envs)
    return gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


def mlp(inputs: int, outputs: int, std: float) -> nn.Sequential:
    return nn.Sequential(
        layer_init(nn.Linear(inputs, 64)),
        nn.Tanh(),
        layer_init(nn.Linear(64, 64)),
        nn.Tanh(),
        layer_init(nn.Linear(64, outputs), std=std),
    )


class Agent(nn.Module):
    def __init__(self, envs: gym.vector.VectorEnv):
        super().__init__()
        n_obs, n_act = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
        self.critic = mlp(n_obs, 1, std=1.0)
        self.actor_mean = mlp(n_obs, n_act, std=0.01)
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        action_mean = self.actor_mean(x)
        probs = Normal(action_mean, self.actor_logstd.expand_as(action_mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def advantages_and_returns(args: Args, rewards, values, dones, next_value, next_done):
    """GAE over the rollout, ``(num_steps, num_envs)`` each."""
    advantages = torch.zeros_like(rewards)
    lastgaelam = 0
    for t in reversed(range(args.num_steps)):
        if t == args.num_steps - 1:
            nextnonterminal, nextvalues = 1.0 - next_done, next_value
        else:
            nextnonterminal, nextvalues = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
        advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
    return advantages, advantages + values


def ppo_loss(args: Args, agent: Agent, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, float]:
    """The clipped PPO objective on one minibatch, and its clip fraction."""
    _, newlogprob, entropy, newvalue = agent.get_action_and_value(batch["obs"], batch["actions"])
    ratio = (newlogprob - batch["logprobs"]).exp()
    mb_advantages = batch["advantages"]
    if args.norm_adv:
        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
    pg_loss = torch.max(
        -mb_advantages * ratio, -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    )
    newvalue = newvalue.view(-1)
    v_loss_unclipped = (newvalue - batch["returns"]) ** 2
    if args.clip_vloss:
        v_clipped = batch["values"] + torch.clamp(newvalue - batch["values"], -args.clip_coef, args.clip_coef)
        v_loss = 0.5 * torch.max(v_loss_unclipped, (v_clipped - batch["returns"]) ** 2).mean()
    else:
        v_loss = 0.5 * v_loss_unclipped.mean()
    loss = pg_loss.mean() - args.ent_coef * entropy.mean() + v_loss * args.vf_coef
    return loss, ((ratio - 1.0).abs() > args.clip_coef).float().mean().item()


def main() -> None:
    args = parse_args()
    batch_size = args.num_envs * args.num_steps
    num_iterations = max(args.total_timesteps // batch_size, 1)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    envs = make_env(args)
    agent = Agent(envs)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    # rollout buffer
    obs = torch.zeros((args.num_steps, args.num_envs) + envs.single_observation_space.shape)
    actions = torch.zeros((args.num_steps, args.num_envs) + envs.single_action_space.shape)
    logprobs, rewards, dones, values = (torch.zeros((args.num_steps, args.num_envs)) for _ in range(4))

    global_step, start_time = 0, time.time()
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs, next_done = torch.Tensor(next_obs), torch.zeros(args.num_envs)
    for iteration in range(1, num_iterations + 1):
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate
        episode_returns = []
        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
                values[step] = value.flatten()
            actions[step], logprobs[step] = action, logprob
            next_obs, reward, terminations, truncations, infos = envs.step(action.numpy())
            rewards[step] = torch.tensor(reward, dtype=torch.float32)
            next_obs, next_done = torch.Tensor(next_obs), torch.Tensor(np.logical_or(terminations, truncations))
            if "episode" in infos:
                episode_returns.extend(infos["episode"]["r"][infos["_episode"]].tolist())

        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages, returns = advantages_and_returns(args, rewards, values, dones, next_value, next_done)

        # flatten the batch, without the autoreset steps (those whose observation ended an episode)
        valid = dones.reshape(-1) == 0
        b = {
            "obs": obs.reshape((-1,) + envs.single_observation_space.shape),
            "actions": actions.reshape((-1,) + envs.single_action_space.shape),
            "logprobs": logprobs.reshape(-1),
            "advantages": advantages.reshape(-1),
            "returns": returns.reshape(-1),
            "values": values.reshape(-1),
        }
        b = {k: v[valid] for k, v in b.items()}

        clipfracs = []
        for _ in range(args.update_epochs):
            for mb_inds in np.array_split(rng.permutation(int(valid.sum())), args.num_minibatches):
                loss, clipfrac = ppo_loss(args, agent, {k: v[mb_inds] for k, v in b.items()})
                clipfracs.append(clipfrac)
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        mean_return = np.mean(episode_returns) if episode_returns else float("nan")
        sps = int(global_step / (time.time() - start_time))
        print(
            f"iteration {iteration}/{num_iterations}: step {global_step}, mean episode return {mean_return:.2f}, "
            f"clip fraction {np.mean(clipfracs):.3f}, SPS {sps}"
        )
    envs.close()


if __name__ == "__main__":
    main()
