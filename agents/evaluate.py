"""Monte Carlo evaluation of master policies: ``coop-auv evaluate`` / ``python -m agents.evaluate``.

    coop-auv evaluate --policies stationary,greedy,runs/ppo/model.zip --episodes 100 --out DIR
    coop-auv evaluate --policies greedy,rllib:runs/all/checkpoint --slaves rllib:runs/all/checkpoint

Every policy flies the same ``--episodes`` seeded episodes (seeds ``--seed``, ``--seed + 1``,
...); with several masters each master runs the policy on its own observation. Prints per
policy the slaves' DR, EKF and MHE RMSE (mean over episodes and 95 % confidence interval,
normal approximation) and mean NEES (over all slaves and steps of all episodes, with the 95 %
chi-square band of the mean of as many independent samples: the samples are correlated in time,
so the band is a reference, not an exact test; :mod:`agents.consistency`), the final MHE error,
the fraction of time in acoustic contact, the master's distance travelled, the slaves' survey
progress (below), and the paired difference of each policy's MHE RMSE to the first policy's on
the same seeds. ``--out DIR``
writes ``results.json``, ``episodes.csv`` (one row per policy and episode, its NEES band that of
the episode's samples) and PNG plots: trajectories with estimates, error vs time, NEES vs time
with its band, a bar chart. Every policy also gets the geometry of its pings and what they
told the slaves (:mod:`agents.diagnostics`: window bearing spread, ranges, information added,
the bound along the flown path): their means in the table, ``results.json`` and
``episodes.csv``, the per-step arrays in ``diagnostics.npz`` and three more plots, which
``coop-auv analyze OUT`` redraws. ``--videos K`` writes the first ``K`` episodes of each
policy as GIFs to ``OUT/videos`` (:mod:`agents.render`). A progress bar shows on a terminal
(``--quiet``: none).

``--policies`` takes ``scripted:NAME``, ``sb3:MODEL.zip`` and ``rllib:CHECKPOINT`` (bare names,
``.zip`` paths and other paths too: :mod:`agents.policy_spec`), all checked and loaded, once each,
before the first episode. ``--engine ray`` runs the episodes on ``--workers`` Ray actors (local
Ray, or the cluster at ``--address``) with the same seeds and the same outputs
(:mod:`agents.ray_eval`). With ``--out``, every finished episode is kept in ``episodes.jsonl``
as it ends (:mod:`agents.journal`); ``--resume`` skips those, and gives the numbers of an
uninterrupted run. Whatever the engine, the episodes and their records are those of
:mod:`agents.episodes`.

``--slaves`` chooses what the slaves fly, the same for every policy: ``mission`` (default: the
zero action, each on its mission) or ``rllib:CHECKPOINT``, the ``slave`` module of a ``coop-auv
train --engine rllib --learn all`` checkpoint, every slave acting deterministically on its own
observation scaled as in training (:class:`agents.rllib_policy.RLlibPolicy`). A checkpoint
without a ``slave`` module, or one trained for another observation size (another ``n_masters``),
is refused before the first episode. ``--engine serial`` and ``ray`` fly it; ``batched`` only
mission-following slaves. Survey progress (``survey_progress``, ``survey m`` in the table) is
how far the slaves got along their mission paths by the episode's end, in metres, the mean over
slaves (the env's ``infos[slave]["mission_progress"]``, what the slave reward pays for: a slave
on its mission at cruise speed makes ``cruise_speed * decision_interval`` a step); it is
reported for mission-following slaves too, so both compare on the same seeds. The journal
records ``--slaves``: ``--resume`` continues only a run of the same slaves.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Sequence
from contextlib import closing
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents import diagnostics, journal
from agents.config_args import (
    CommandParser,
    UsageError,
    add_config_arguments,
    add_quiet_argument,
    blame,
    config_from_args,
    shows_progress,
)
from agents.consistency import BAND_NOTE, band_text, nees_fields
from agents.episodes import Episode, Runner, serial_runner
from agents.policy_spec import FORMS, MISSION, SLAVE_FORMS, load_policies, load_policy, parse_slaves, parse_specs
from coop_auv_env.config import EnvConfig
from coop_auv_env.pipeline import ESTIMATORS

Z95 = 1.96
FPS = 10.0  #: frames per second of ``--videos``


def summarize(episodes: list[Episode]) -> dict[str, float]:
    """Mean over episodes of each metric (of the geometry's, :data:`agents.diagnostics.METRICS`,
    over the episodes where it is defined: a spread or range needs a ping); ``*_ci``: the 95 %
    half-width of the RMSE means; ``*_nees*``: the mean NEES over every slave and step of the
    episodes, and its band."""
    table = [e.metrics() for e in episodes]
    out = {k: float(np.mean([t[k] for t in table])) for k in table[0]}
    out |= {k: diagnostics.defined_mean(np.array([t[k] for t in table])) for k in diagnostics.METRICS}
    for k in ESTIMATORS:
        values = np.array([t[f"{k}_rmse"] for t in table])
        sd = values.std(ddof=1) if len(values) > 1 else 0.0
        out[f"{k}_rmse_ci"] = float(Z95 * sd / np.sqrt(len(values)))
        out |= nees_fields(k, np.stack([e.nees[k] for e in episodes]))
    return out


def paired_difference(episodes: list[Episode], reference: list[Episode]) -> tuple[float, float]:
    """Mean and 95 % half-width of the per-episode MHE RMSE difference to ``reference`` (the same
    seeds, so the episodes' own difficulty cancels)."""
    diff = np.array([a.metrics()["mhe_rmse"] - b.metrics()["mhe_rmse"] for a, b in zip(episodes, reference)])
    sd = diff.std(ddof=1) if len(diff) > 1 else 0.0
    return float(diff.mean()), float(Z95 * sd / np.sqrt(len(diff)))


def summarize_all(results: dict[str, list[Episode]]) -> dict[str, dict[str, float]]:
    """:func:`summarize` per policy plus the paired MHE difference to the first policy."""
    reference = next(iter(results))
    summary = {}
    for name, episodes in results.items():
        diff, ci = paired_difference(episodes, results[reference])
        summary[name] = summarize(episodes) | {"mhe_rmse_minus_first": diff, "mhe_rmse_minus_first_ci": ci}
    return summary


def evaluate(
    config: EnvConfig,
    specs: Sequence[str],
    episodes: int,
    seed: int,
    kept: journal.Journal | None = None,
    runner: Runner | None = None,
    progress: bool = False,
) -> dict[str, list[Episode]]:
    """Each policy of ``specs`` (:func:`agents.policy_spec.parse_specs`) over the seeds ``seed``,
    ``seed + 1``, ...: its episodes by label. Episodes already ``kept`` are taken from there, the
    others run by ``runner`` (default: here, each policy loaded once first) and kept as each ends
    (with a progress bar on stderr if ``progress``)."""
    parsed = parse_specs(specs)
    kept = kept or journal.Journal(None, {})
    runner = runner or serial_runner(config, load_policies(parsed, config))
    jobs = [(spec.label, seed + k) for spec in parsed for k in range(episodes)]
    todo = [job for job in jobs if job not in kept]
    with closing(runner(todo)) as stream:  # closed at once: a Ray runner shuts its workers down
        for job, episode in zip(tqdm(todo, desc="evaluate", unit="episode", disable=not progress), stream):
            kept.write(job, episode.arrays())
    return {s.label: [Episode.from_arrays(kept.done[(s.label, seed + k)]) for k in range(episodes)] for s in parsed}


def print_table(summary: dict[str, dict[str, float]], slaves: str = MISSION) -> None:
    estimators = ("mhe", "ekf", "dr")
    head = "".join(f"{f'{k.upper()} RMSE':>16}{'NEES':>8}" for k in estimators)
    head = f"{'policy':<28}{head}{'NEES band':>15}{'final MHE':>11}{'contact':>9}{'dist km':>9}{'survey m':>10}"
    print(head + f"{'MHE - first':>17}")
    for name, s in summary.items():
        cells = "".join(f"{s[f'{k}_rmse']:>9.2f} ±{s[f'{k}_rmse_ci']:>5.2f}{s[f'{k}_nees']:>8.3g}" for k in estimators)
        label = name if len(name) <= 27 else "…" + name[-26:]
        tail = f"{s['final_mhe_error']:>11.2f}{s['contact_fraction']:>9.2f}{s['distance_travelled'] / 1000:>9.2f}"
        tail += f"{s['survey_progress']:>10.0f}"
        paired = f"{s['mhe_rmse_minus_first']:>10.2f} ±{s['mhe_rmse_minus_first_ci']:>5.2f}"
        print(f"{label:<28}{cells}{band_text(s, 'mhe'):>15}{tail}{paired}")
    print("RMSE in metres (mean over episodes ± 95 % CI); contact: fraction of slave-steps with a range;")
    print("MHE - first: per-episode MHE RMSE minus the first policy's on the same seed (mean ± 95 % CI);")
    print(f"survey m: the slaves' progress along their mission paths by the episode's end (slaves: {slaves});")
    print("NEES: the mean over all slaves and steps of all episodes (as many for each estimator: one band);")
    print(BAND_NOTE)


def write_outputs(out: Path, config: EnvConfig, results: dict[str, list[Episode]], summary: dict) -> None:
    from agents.experiments import plots  # matplotlib only when writing files

    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    with open(out / "episodes.csv", "w", newline="") as f:
        rows = [
            {"policy": name, "episode": k} | e.metrics() for name, eps in results.items() for k, e in enumerate(eps)
        ]
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plots.trajectories(out / "trajectories.png", config, {n: eps[0] for n, eps in results.items()})
    plots.error_vs_time(out / "error_vs_time.png", config, results)
    plots.nees_vs_time(out / "nees_vs_time.png", config, results)
    plots.comparison(out / "comparison.png", summary)
    diagnostics.write(out, config, results, rows)


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv evaluate", description=__doc__.splitlines()[0], epilog=BAND_NOTE)
    parser.add_argument(
        "--policies",
        default="stationary,greedy",
        help=f"comma-separated {FORMS} (a bare .zip: SB3)",
    )
    parser.add_argument(
        "--slaves",
        type=str.strip,
        default=MISSION,
        help=f"{SLAVE_FORMS}: what every slave flies (the slave module of a --learn all checkpoint; "
        "engines serial and ray)",
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--out", type=Path, default=None, help="folder for results.json, episodes.csv, plots")
    parser.add_argument(
        "--engine",
        default="serial",
        choices=["serial", "batched", "ray"],
        help="batched: each SB3 model's episodes side by side on the batched core, the same episodes much "
        "faster; ray: episodes on Ray workers, same results",
    )
    parser.add_argument("--workers", type=int, default=None, help="ray: worker actors (default: one per CPU)")
    parser.add_argument("--address", default=None, help="ray: a running Ray cluster (default: start Ray locally)")
    parser.add_argument("--resume", action="store_true", help="skip the episodes already kept in OUT/episodes.jsonl")
    parser.add_argument(
        "--videos", type=int, default=0, metavar="K", help="write the first K episodes of each policy to OUT/videos"
    )
    add_quiet_argument(parser)
    add_config_arguments(parser)
    return parser


def check_arguments(args: argparse.Namespace) -> None:
    """A :class:`UsageError` naming the first bad option."""
    if args.episodes < 1:
        raise UsageError(f"--episodes: must be >= 1, got {args.episodes}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    if args.resume and args.out is None:
        raise UsageError("--resume: needs --out, the folder of the run to resume")
    if args.videos < 0:
        raise UsageError(f"--videos: must be >= 0, got {args.videos}")
    if args.videos and args.out is None:
        raise UsageError("--videos: needs --out, the folder to write OUT/videos in")
    if args.engine == "batched" and args.slaves != MISSION:
        raise UsageError("--slaves: --engine batched flies mission-following slaves only; use --engine serial or ray")


def prepared_runner(args: argparse.Namespace, config: EnvConfig) -> Runner:
    """The ``--engine``'s runner, every ``--policies`` spec and ``--slaves`` checked and loaded
    (once) first."""
    with blame("--policies"):
        specs = parse_specs(args.policies.split(","))
        policies = load_policies(specs, config)
    with blame("--slaves"):
        slaves = parse_slaves(args.slaves)
        slave_policy = None if slaves is None else load_policy(slaves, config)
    if args.engine == "serial":
        return serial_runner(config, policies, slave_policy)
    if args.engine == "batched":
        from agents.batched_eval import batched_runner  # SB3 (torch) only for this engine

        return batched_runner(config, policies)
    from agents.ray_eval import ray_runner  # the workers load their own copies

    return ray_runner(config, specs, args.workers, args.address, slaves)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    args = build_parser().parse_args(argv)
    check_arguments(args)
    config, _ = config_from_args(args)
    runner = prepared_runner(args, config)
    path = None if args.out is None else args.out / journal.FILENAME
    with blame("--out"):
        kept = journal.Journal(path, journal.run_description("evaluate", config, slaves=args.slaves), args.resume)
    with kept:
        results = evaluate(
            config, args.policies.split(","), args.episodes, args.seed, kept, runner, shows_progress(args)
        )
    summary = summarize_all(results)
    print_table(summary, args.slaves)
    diagnostics.print_table(summary)
    if args.out is not None:
        write_outputs(args.out, config, results, summary)
        figures = ", ".join(["trajectories.png", "error_vs_time.png", "nees_vs_time.png", "comparison.png"])
        figures += ", " + ", ".join(diagnostics.FIGURES)
        print(f"wrote {args.out}/results.json, episodes.csv, {diagnostics.FILENAME}, {figures}")
    if args.videos:
        count = min(args.videos, args.episodes)
        write_videos(args.out / "videos", config, args.policies.split(","), count, args.seed, args.slaves)
    return summary


def write_videos(
    folder: Path, config: EnvConfig, specs: Sequence[str], count: int, seed: int, slaves: str = MISSION
) -> None:
    """The first ``count`` episodes of each policy of ``specs`` as ``LABEL_seedS.gif`` in ``folder``
    (:mod:`agents.render`; the episodes evaluated, flown again with rendering on, the slaves
    flying ``slaves``)."""
    from agents.render import episode_frames, file_label, write_video  # matplotlib only for videos

    parsed, slave_spec = parse_specs(specs), parse_slaves(slaves)
    slave_policy = None if slave_spec is None else load_policy(slave_spec, config)
    for label, policy in load_policies(parsed, config).items():
        for s in range(seed, seed + count):
            path = folder / f"{file_label(label)}_seed{s}.gif"
            write_video(path, episode_frames(config, policy, s, slave_policy=slave_policy), FPS)
            print(f"wrote {path}")


if __name__ == "__main__":
    from agents.cli import run

    run("evaluate")
