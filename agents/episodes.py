"""The episode runner that every evaluation engine shares: an :class:`Episode`'s record and metrics,
:func:`run_episode` on the PettingZoo env, and the :data:`Runner` protocol (jobs in, episodes out in
order) with its serial implementation; :mod:`agents.batched_eval` and :mod:`agents.ray_eval` are
the others, all run by :func:`agents.evaluate.evaluate`.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agents import diagnostics
from agents.consistency import nees_fields
from agents.policies import MasterPolicy
from coop_auv_env.config import EnvConfig
from coop_auv_env.dataset import own_copies
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.logs import measurements_from_infos
from coop_auv_env.pipeline import ESTIMATORS
from estimators import PARAMETERS

GROUPS = ("errors", "nees", "diagnostics")  #: the episode's arrays by name, ``group.name`` in the journal
RECORDS = ("contact", "masters", "slaves", "mhe", "progress")  #: the episode's other arrays
Job = tuple[str, int]  #: an episode to run: (policy label, seed)
Runner = Callable[[Sequence[Job]], Generator["Episode", None, None]]  #: the jobs' episodes, in order


@dataclass
class Episode:
    """One episode's record: errors and NEES ``(T, S)`` by estimator, contact ``(T, S)``, true
    master ``(T + 1, M, 2)`` and slave ``(T + 1, S, 2)`` positions, MHE estimates ``(T + 1, S, 2)``,
    the slaves' mission progress ``(T, S)`` (m along their mission paths, the env's
    ``infos[slave]["mission_progress"]``) and the ping geometry and information by name
    (:func:`agents.diagnostics.episode_diagnostics`)."""

    errors: dict[str, np.ndarray]
    nees: dict[str, np.ndarray]
    contact: np.ndarray
    masters: np.ndarray
    slaves: np.ndarray
    mhe: np.ndarray
    progress: np.ndarray
    master_return: float
    diagnostics: dict[str, np.ndarray]

    def metrics(self) -> dict[str, float]:
        out = {f"{k}_rmse": float(np.sqrt((e**2).mean())) for k, e in self.errors.items()}
        for k, v in self.nees.items():
            out |= nees_fields(k, v)
        out["final_mhe_error"] = float(np.sqrt((self.errors["mhe"][-1] ** 2).mean()))
        out["contact_fraction"] = float(self.contact.mean())
        out["distance_travelled"] = float(np.linalg.norm(np.diff(self.masters, axis=0), axis=-1).sum(0).mean())
        out["survey_progress"] = float(self.progress[-1].mean())  # m along the path, mean over slaves
        out["master_return"] = self.master_return
        return out | diagnostics.episode_metrics(self.diagnostics)

    def arrays(self) -> dict[str, np.ndarray]:
        """The episode as flat named arrays (:mod:`agents.journal`), inverse of :meth:`from_arrays`."""
        out = {f"{group}.{k}": v for group in GROUPS for k, v in getattr(self, group).items()}
        out |= {k: getattr(self, k) for k in RECORDS}
        return out | {"master_return": np.array(self.master_return)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Episode:
        by = {
            group: {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(f"{group}.")} for group in GROUPS
        }
        if not by["diagnostics"]:
            raise ValueError("an episode kept by an older version (no diagnostics): use another --out")
        rest = {k: arrays[k] for k in RECORDS}
        return cls(**by, **rest, master_return=float(arrays["master_return"]))


def pilots(env: CoopAUVEnv, policy: MasterPolicy, seed: int, slave_policy: MasterPolicy | None = None) -> dict:
    """By agent, the controllers of the episode of ``seed``, reset: every master its own copy of
    ``policy`` and, with a ``slave_policy``, every slave its own copy of that (without, the slaves
    are left out: they take the zero action, their missions)."""
    out = own_copies(policy, env.masters)
    if slave_policy is not None:
        out |= own_copies(slave_policy, env.slaves)
    for pilot in out.values():
        pilot.reset(env.config, seed)
    return out


def run_episode(env: CoopAUVEnv, policy: MasterPolicy, seed: int, slave_policy: MasterPolicy | None = None) -> Episode:
    """The episode of ``seed`` with the masters flying ``policy`` and the slaves ``slave_policy``
    (default: their missions), :func:`pilots`."""
    observations, infos = env.reset(seed=seed)
    controllers = pilots(env, policy, seed, slave_policy)
    masters = [[infos[a]["true_position"] for a in env.masters]]
    slaves = [[infos[a]["true_position"] for a in env.slaves]]
    mhe = [[infos[a]["estimates"]["mhe"] for a in env.slaves]]
    prior_cov = np.array([infos[a]["covariances"]["dr"] for a in env.slaves])
    true_parameters = np.array([[infos[a]["true_parameters"][p] for p in PARAMETERS] for a in env.slaves])
    errors, nees, contact, total = {k: [] for k in ESTIMATORS}, {k: [] for k in ESTIMATORS}, [], 0.0
    measured, information, progress = [], [], []
    while env.agents:
        actions = {a: pilot.act(observations[a]) for a, pilot in controllers.items()}
        observations, rewards, _, _, infos = env.step(actions)
        total += rewards[env.masters[0]]
        for k in ESTIMATORS:
            errors[k].append([infos[a]["errors"][k] for a in env.slaves])
            nees[k].append([infos[a]["nees"][k] for a in env.slaves])
        contact.append([any(p is not None for p in infos[a]["measurements"]["ranges"]) for a in env.slaves])
        measured.append(measurements_from_infos(infos, env.slaves))
        information.append([infos[a]["information"] for a in env.slaves])
        masters.append([infos[a]["true_position"] for a in env.masters])
        slaves.append([infos[a]["true_position"] for a in env.slaves])
        mhe.append([infos[a]["estimates"]["mhe"] for a in env.slaves])
        progress.append([infos[a]["mission_progress"] for a in env.slaves])
    return Episode(
        {k: np.array(v) for k, v in errors.items()},
        {k: np.array(v) for k, v in nees.items()},
        np.array(contact),
        np.array(masters),
        np.array(slaves),
        np.array(mhe),
        np.array(progress),
        total,
        diagnostics.episode_diagnostics(
            env.config,
            np.array(mhe),
            np.array(slaves),
            prior_cov,
            true_parameters,
            [motion for motion, _ in measured],
            [ranges for _, ranges in measured],
            np.array(information),
        ),
    )


def serial_runner(
    config: EnvConfig, policies: Mapping[str, MasterPolicy], slave_policy: MasterPolicy | None = None
) -> Runner:
    """Runs jobs in this process, with the ``policies`` loaded (by label) and the ``slave_policy``
    (default: the slaves fly their missions)."""

    def run(jobs: Sequence[Job]) -> Generator[Episode, None, None]:
        env = CoopAUVEnv(config=config)
        for label, seed in jobs:
            yield run_episode(env, policies[label], seed, slave_policy)

    return run
