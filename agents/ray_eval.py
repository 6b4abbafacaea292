"""Monte Carlo evaluation episodes spread over Ray workers: ``coop-auv evaluate --engine ray``.

Each worker is an actor with one env and the policies it has loaded; the ``(policy, seed)``
episodes go to whichever worker is free and come back in seed order, so the episodes, and every
number computed from them, are those of :func:`agents.episodes.serial_runner`: an episode
depends only on its seed and the policy (both are reset per episode). Policy paths are made
absolute for the workers; on a remote cluster they must exist on every node.
"""

from __future__ import annotations

from collections.abc import Generator, Sequence

import ray
from ray.util import ActorPool

from agents.episodes import Episode, Job, Runner, run_episode
from agents.policies import MasterPolicy
from agents.policy_spec import PolicySpec
from agents.rllib import init_ray
from coop_auv_env.config import EnvConfig
from coop_auv_env.env import CoopAUVEnv


@ray.remote(num_cpus=1)
class EpisodeWorker:
    """Runs seeded episodes of ``config``, loading each policy once (the ``slaves`` policy, if
    any, at the start)."""

    def __init__(self, config: EnvConfig, specs: Sequence[PolicySpec], slaves: PolicySpec | None = None) -> None:
        self.env = CoopAUVEnv(config=config)
        self.specs = {spec.label: spec for spec in specs}
        self.policies: dict[str, MasterPolicy] = {}
        self.slave_policy = None if slaves is None else slaves.load()

    def run(self, label: str, seed: int) -> Episode:
        if label not in self.policies:
            self.policies[label] = self.specs[label].load()
        return run_episode(self.env, self.policies[label], seed, self.slave_policy)


def ray_runner(
    config: EnvConfig,
    specs: Sequence[PolicySpec],
    workers: int | None = None,
    address: str | None = None,
    slaves: PolicySpec | None = None,
) -> Runner:
    """Runs jobs on ``workers`` Ray actors (default: one per CPU of the cluster), started locally
    or on the cluster at ``address``, the slaves flying ``slaves`` (default: their missions); the
    episodes come back in the jobs' order. Policy paths are made absolute for the workers (on a
    remote cluster they must exist on every node)."""
    located = [spec.resolved() for spec in specs]
    slaves = None if slaves is None else slaves.resolved()

    def run(jobs: Sequence[Job]) -> Generator[Episode, None, None]:
        started = init_ray(address, num_cpus=workers)
        try:
            cpus = max(int(ray.cluster_resources().get("CPU", 1)), 1)
            if workers is not None and workers > cpus:  # an actor beyond the CPUs would wait forever
                raise ValueError(f"--workers: at most the cluster's {cpus} CPUs, got {workers}")
            actors = [EpisodeWorker.remote(config, located, slaves) for _ in range(min(workers or cpus, len(jobs)))]
            try:
                yield from ActorPool(actors).map(lambda actor, job: actor.run.remote(*job), jobs)
            finally:  # free their CPUs on a cluster that outlives this call (a worker's error is raised as it is)
                for actor in actors:
                    ray.kill(actor)
        finally:
            if started:
                ray.shutdown()

    return run
