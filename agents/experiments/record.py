"""Record seeded episodes for offline estimator research: ``coop-auv record``.

    coop-auv record --episodes 10 --out runs/paper.npz --preset paper --policy circle

Flies ``--episodes`` episodes (seeds ``--seed``, ``--seed + 1``, ...) with a master policy
(``--policy``: a scripted name, or a spec of :mod:`agents.policy_spec`) and writes the truths and
every measurement to one ``.npz`` file, the versioned format of :mod:`coop_auv_env.dataset`.
Each finished episode is kept in ``OUT.episodes.jsonl`` as it ends (:mod:`agents.journal`);
``--resume`` skips those. Replay the file with ``coop_auv_env.dataset.run_estimators(FILE)``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents import journal
from agents.config_args import (
    CommandParser,
    UsageError,
    add_config_arguments,
    add_quiet_argument,
    blame,
    config_from_args,
    shows_progress,
)
from agents.policy_spec import FORMS, load_policy, parse_spec
from coop_auv_env import dataset


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv record", description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--policy", default="circle", help=f"the master policy: {FORMS}")
    parser.add_argument("--resume", action="store_true", help="skip the episodes already kept in OUT.episodes.jsonl")
    add_quiet_argument(parser)
    add_config_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> dataset.Dataset:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise UsageError(f"--episodes: must be >= 1, got {args.episodes}")
    if args.out.suffix != ".npz":
        raise UsageError(f"--out: must be a .npz file, got {args.out}")
    config, _ = config_from_args(args)
    with blame("--policy"):
        spec = parse_spec(args.policy)
        policy = load_policy(spec, config)
    run = journal.run_description("record", config, policy=spec.label)
    with blame("--out"):
        kept = journal.Journal(args.out.with_suffix(".episodes.jsonl"), run, args.resume)
    with kept:
        data = journal.record(
            kept, config, policy, args.episodes, args.seed, progress="recording" if shows_progress(args) else None
        )
    data.save(args.out)
    print(
        f"wrote {args.out}: {data.episodes} episodes x {data.steps} steps, {config.n_slaves} slaves, "
        f"{config.n_masters} masters, format_version {dataset.FORMAT_VERSION}"
    )
    return data


if __name__ == "__main__":
    from agents.cli import run

    run("record")
