"""SB3 master models flown over many seeded episodes at once on the batched core.

``coop-auv evaluate --engine batched`` runs each SB3 model's episodes side by side in one
:class:`coop_auv_env.core.EnvCore` (one network call per step for all of them) and the other
policies serially. Env ``e`` of a core seeded ``s`` runs the episode of the PettingZoo env reset
with seed ``s`` (tested bit for bit), so the episodes are those of ``--engine serial``; only the
network's batched float rounding can move an action in its last bits.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping, Sequence

import numpy as np

from agents.diagnostics import episode_diagnostics
from agents.episodes import Episode, Job, Runner, serial_runner
from agents.policies import MasterPolicy
from agents.sb3_policy import SB3Policy
from coop_auv_env.config import EnvConfig
from coop_auv_env.core import EnvCore
from coop_auv_env.dataset import RANGE_FIELDS
from coop_auv_env.pipeline import ESTIMATORS
from estimators import Motion, Ranges

BATCH = 100  #: episodes per core: beyond, a step's cost grows with the batch and memory with it


def batched_episodes(config: EnvConfig, policy: SB3Policy, seeds: Sequence[int]) -> list[Episode]:
    """The episodes of ``seeds`` flown by ``policy`` (every master, each with its own frames and
    state), side by side on one core; as :func:`agents.episodes.run_episode` records them."""
    e, m, s = len(seeds), config.n_masters, config.n_slaves
    core = EnvCore(config, e)
    master_obs, _ = core.reset([np.random.default_rng(int(seed)) for seed in seeds])
    policy.reset(config)
    state = core.sim.state
    masters, slaves = [state.masters.position.copy()], [state.slaves.position.copy()]
    mhe = [core.estimate("mean", "mhe")[..., :2].copy()]
    prior_cov, true_parameters = core.estimate("cov", "dr").copy(), core.sim.true_parameters()
    errors, nees = {k: [] for k in ESTIMATORS}, {k: [] for k in ESTIMATORS}
    contact, total, measured, information, progress = [], np.zeros(e), [], [], []
    for _ in range(config.max_cycles):
        actions = policy.act_batch(master_obs.reshape(e * m, -1)).reshape(e, m, 2)
        step = core.step(actions, np.zeros((e, s, 2)))
        master_obs, result = step.master_obs, step.result
        total += step.master_rewards[:, 0]
        for k in ESTIMATORS:
            errors[k].append(step.errors[k])
            nees[k].append(step.nees[k])
        contact.append(result.ranges.mask.reshape(e, s, -1).any(-1))
        measured.append((result.slave_motion, result.ranges))
        information.append(core.estimates.information.reshape(e, s))
        masters.append(result.masters.position.copy())
        slaves.append(result.slaves.position.copy())
        mhe.append(core.estimate("mean", "mhe")[..., :2].copy())
        progress.append(result.mission_progress.copy())
    stacked = {
        "errors": {k: np.stack(v, 1) for k, v in errors.items()},
        "nees": {k: np.stack(v, 1) for k, v in nees.items()},
        "contact": np.stack(contact, 1),
        "masters": np.stack(masters, 1),
        "slaves": np.stack(slaves, 1),
        "mhe": np.stack(mhe, 1),
        "progress": np.stack(progress, 1),
        "information": np.stack(information, 1),
    }
    return [
        Episode(
            {k: v[i] for k, v in stacked["errors"].items()},
            {k: v[i] for k, v in stacked["nees"].items()},
            stacked["contact"][i],
            stacked["masters"][i],
            stacked["slaves"][i],
            stacked["mhe"][i],
            stacked["progress"][i],
            float(total[i]),
            episode_diagnostics(
                config,
                stacked["mhe"][i],
                stacked["slaves"][i],
                prior_cov[i],
                true_parameters[i],
                *rows_of(measured, slice(i * s, (i + 1) * s)),
                stacked["information"][i],
            ),
        )
        for i in range(e)
    ]


def rows_of(steps: Sequence[tuple[Motion, Ranges]], rows: slice) -> tuple[list[Motion], list[Ranges]]:
    """The motions and ranges of one env's estimator ``rows`` (``env * S + i``) of every step."""
    motions = [Motion(m.displacement[rows].copy(), m.covariance[rows].copy()) for m, _ in steps]
    ranges = [Ranges(**{name: getattr(r, name)[rows].copy() for name in RANGE_FIELDS}) for _, r in steps]
    return motions, ranges


def batched_runner(config: EnvConfig, policies: Mapping[str, MasterPolicy]) -> Runner:
    """Runs jobs in this process: an SB3 policy's consecutive jobs :data:`BATCH` at a time on the
    batched core, any other policy's serially (:func:`agents.episodes.serial_runner`)."""
    serial = serial_runner(config, policies)

    def run(jobs: Sequence[Job]) -> Generator[Episode, None, None]:
        k = 0
        while k < len(jobs):
            label = jobs[k][0]
            if not isinstance(policies[label], SB3Policy):
                yield from serial(jobs[k : k + 1])
                k += 1
                continue
            end = k
            while end < len(jobs) and end - k < BATCH and jobs[end][0] == label:
                end += 1
            yield from batched_episodes(config, policies[label], [seed for _, seed in jobs[k:end]])
            k = end

    return run
