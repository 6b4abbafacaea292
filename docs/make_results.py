"""Regenerate the tables and figures of the Results page from the commands that produce them.

    python docs/make_results.py [NAME ...] [--list] [--render] [--jobs N]

Each experiment runs its commands (``coop-auv`` commands or benchmark scripts) in a scratch
folder, then writes ``docs/results/NAME.md`` (the table, then the commands, the commit and the
date that produced it), ``docs/results/NAME.json`` (the last command's ``results.json``, or a
benchmark's last JSON line, with that provenance) and copies its
figures to ``docs/results/NAME_FIGURE.png``. The Results and Geometry pages include the ``.md``
files, so their tables are not typed by hand. ``--render`` rewrites the ``.md`` files from the kept ``.json``
without running anything. With no names, every experiment runs (hours: the learned masters train
three policies). The trainings before an experiment's last command are independent (each trains
into its own folder), and so are the other commands before it, which run after the trainings:
``--jobs N`` runs N of each at a time. A command can be pinned to a commit of the
history (``Experiment.at``): it runs from a worktree of that commit, its code first on the path,
so results of code no longer in the checkout are regenerated too. ``rllib_masters`` and
``rllib_settings`` need the ``rllib`` extra (in its own environment).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from agents.evaluate import Z95
from coop_auv_env.pipeline import ESTIMATORS

ROOT = Path(__file__).resolve().parent.parent
ESTIMATES = ("dr", "ekf", "mhe")  #: the estimators of a synthetic case, in table order
RESULTS = ROOT / "docs" / "results"


@dataclass(frozen=True)
class Experiment:
    """``commands`` run in order (``{scratch}`` is the scratch folder); the last one's ``--out`` is read."""

    commands: tuple[tuple[str, ...], ...]
    table: Callable[[dict], str]
    figures: tuple[tuple[str, str], ...] = ()  #: (file the last command writes, caption)
    labels: tuple[tuple[str, str], ...] = ()  #: policy spec -> the name shown in a table
    per_episode: tuple[str, ...] = ()  #: ``episodes.csv`` columns kept per policy, for a table's statistics
    #: per command, the commit it runs at (in a worktree of it; "" or none: the checkout): results of
    #: code no longer in the checkout, regenerated from the history
    at: tuple[str, ...] = ()
    #: earlier ``evaluate`` commands' ``--out`` folders (under ``{scratch}``) whose evaluations the
    #: table reads too, as ``results["earlier"][folder]``
    earlier: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.at and len(self.at) != len(self.commands):
            raise ValueError(f"at: one commit per command ({len(self.commands)}), got {len(self.at)}")
        written = {c[c.index("--out") + 1] for c in self.commands[:-1] if c[0] == "evaluate" and "--out" in c}
        unwritten = [f for f in self.earlier if f"{{scratch}}/{f}" not in written]
        if unwritten:
            raise ValueError(f"earlier: no earlier evaluate command writes {{scratch}}/{unwritten[0]}")

    @property
    def pins(self) -> tuple[str, ...]:
        """Each command's commit (``at``, or ``""`` for the checkout throughout)."""
        return self.at or ("",) * len(self.commands)


def estimator_table(results: dict) -> str:
    """``reproduce-paper``'s results: RMSE with its 95 % interval, over the bound, mean NEES with its band."""
    band = f"[{results['mhe_nees_lo']:.2f}, {results['mhe_nees_hi']:.2f}]"
    rows = ["| estimator | RMSE (m) | ± 95 % | / √PCRLB | NEES |", "|---|---|---|---|---|"]
    for e in ESTIMATORS:
        r = {k: results[f"{e}_{k}"] for k in ("rmse", "rmse_ci", "over_pcrlb", "nees")}
        rows.append(f"| {e.upper()} | {r['rmse']:.2f} | {r['rmse_ci']:.2f} | {r['over_pcrlb']:.2f} | {r['nees']:.3g} |")
    rows.append(f"| √PCRLB | {results['pcrlb_rmse']:.2f} | | 1 | |")
    after = f"{results['runs']} runs of {results['steps']} steps, after the first window; NEES band {band}."
    return "\n".join(rows) + f"\n\n{after}"


POLICY_HEADER = (
    "| policy | MHE RMSE (m) / NEES | EKF RMSE / NEES | DR RMSE | contact | distance (km) | MHE − {}, paired (m) |"
)


def policy_row(label: str, r: dict, paired: str) -> str:
    """One policy's row of :data:`POLICY_HEADER` from its ``evaluate`` summary ``r``."""
    return (
        f"| {label} | {r['mhe_rmse']:.2f} ± {r['mhe_rmse_ci']:.2f} / {r['mhe_nees']:.2f} | "
        f"{r['ekf_rmse']:.2f} / {r['ekf_nees']:.2f} | {r['dr_rmse']:.2f} | {r['contact_fraction']:.2f} | "
        f"{r['distance_travelled'] / 1000:.2f} | {paired} |"
    )


def policy_note(results: dict) -> str:
    """The episode count and NEES band under a table of ``evaluate``'s policies."""
    some = next(iter(results["policies"].values()))
    return (
        f"{results['episodes']} episodes; ± is the 95 % interval over episodes; "
        f"NEES band [{some['mhe_nees_lo']:.2f}, {some['mhe_nees_hi']:.2f}]."
    )


def policy_table(results: dict) -> str:
    """``evaluate``'s results: per policy the MHE RMSE and NEES, EKF, DR, contact, distance, paired difference."""
    labels = dict(results["labels"])
    first = next(iter(results["policies"]))
    rows = [POLICY_HEADER.format(labels.get(first, first)), "|---" * 7 + "|"]
    for spec, r in results["policies"].items():
        paired = "0" if spec == first else f"{r['mhe_rmse_minus_first']:+.2f} ± {r['mhe_rmse_minus_first_ci']:.2f}"
        rows.append(policy_row(labels.get(spec, spec), r, paired))
    return "\n".join(rows) + "\n\n" + policy_note(results)


def paired(errors: np.ndarray, reference: np.ndarray) -> str:
    """The mean per-episode difference ``errors - reference`` with its 95 % half-width, and in per
    cent of the reference's mean."""
    diff = errors - reference
    ci = Z95 * diff.std(ddof=1) / np.sqrt(len(diff))
    return f"{diff.mean():+.2f} ± {ci:.2f} ({100 * diff.mean() / reference.mean():+.1f} %)"


def before_after_table(results: dict) -> str:
    """The earlier evaluation's policy (``before``, run at the first command's commit) and the last
    one's (at the last command's), each named with its commit, paired per episode with the first."""
    before, after = results["earlier"]["before"], results
    if before["episodes"] != after["episodes"]:
        raise ValueError(
            f"the evaluations flew {before['episodes']} and {after['episodes']} episodes; pairing needs the same"
        )
    (spec, old), (_, new) = next(iter(before["policies"].items())), next(iter(after["policies"].items()))
    errors = (np.asarray(run["per_episode"][spec]["mhe_rmse"]) for run in (after, before))
    first, last = ((c or results["commit"])[:7] for c in (results["at"][0], results["at"][-1]))
    rows = [POLICY_HEADER.format("before"), "|---" * 7 + "|"]
    rows.append(policy_row(f"{spec} at commit {first}", old, "0"))
    rows.append(policy_row(f"{spec} at commit {last}", new, paired(*errors)))
    return "\n".join(rows) + "\n\n" + policy_note(after)


def budget_table(results: dict) -> str:
    """Per policy, its distance and in each world of :data:`WORLDS` (the earlier evaluations, then the
    last) the MHE RMSE, its mean NEES and the bound along the policy's own paths."""
    if list(results["earlier"]) != list(WORLDS)[:-1]:
        raise ValueError(f"the earlier evaluations are {list(results['earlier'])}, not the worlds {list(WORLDS)[:-1]}")
    worlds = [*results["earlier"].values(), results]
    labels = dict(results["labels"])
    rows = ["| policy | distance (km) | " + " | ".join(label for label, _ in WORLDS.values()) + " |"]
    rows.append("|---" * (2 + len(worlds)) + "|")
    for spec in results["policies"]:
        each = [w["policies"][spec] for w in worlds]
        cells = (f"{r['mhe_rmse']:.2f} ({r['mhe_nees']:.2f}) / {r['pcrlb_rmse']:.2f}" for r in each)
        distance = each[0]["distance_travelled"] / 1000
        rows.append(f"| {labels.get(spec, spec)} | {distance:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + (
        f"\n\nMHE RMSE (m), its mean NEES in brackets, / the bound along the policy's own paths (m, `PCRLB`), "
        f"{results['episodes']} episodes, the same seeds in every world; distance: in the first world."
    )


def tail_table(results: dict) -> str:
    """:func:`policy_table`, then per policy the median MHE RMSE and the episodes above
    :data:`LOST` m with their share of the mean."""
    labels = dict(results["labels"])
    rows = [f"| policy | median MHE RMSE (m) | episodes above {LOST:g} m | their share of the mean (m) |"]
    rows.append("|---|---|---|---|")
    for spec, columns in results["per_episode"].items():
        errors = np.asarray(columns["mhe_rmse"])
        tail = errors[errors > LOST]
        rows.append(
            f"| {labels.get(spec, spec)} | {np.median(errors):.2f} | {len(tail)} | {tail.sum() / len(errors):.2f} |"
        )
    return policy_table(results) + "\n\n" + "\n".join(rows)


def geometry_table(results: dict) -> str:
    """``evaluate``'s geometry per policy (:data:`agents.diagnostics.METRICS`), then Spearman's rank
    correlation of the episodes' MHE RMSE with the window's min eigenvalue and circular spread,
    over all episodes and over the moving masters' (all but ``stationary``)."""
    labels = dict(results["labels"])
    rows = [
        "| policy | MHE RMSE (m) | PCRLB (m) | min eig (m⁻²) | circ spread | range (m) | info | contact | dist (km) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for spec, r in results["policies"].items():
        rows.append(
            f"| {labels.get(spec, spec)} | {r['mhe_rmse']:.2f} ± {r['mhe_rmse_ci']:.2f} | {r['pcrlb_rmse']:.2f} "
            f"| {r['window_min_eigenvalue']:.4f} | {r['window_circular_spread']:.4f} | {r['mean_ping_range']:.0f} "
            f"| {r['information_per_slave']:.1f} | {r['contact_fraction']:.2f} | {r['distance_travelled'] / 1000:.2f} |"
        )
    per_episode = results["per_episode"]
    moving = {spec: v for spec, v in per_episode.items() if spec != "stationary"}

    def rank(column: str, policies: dict) -> str:
        error = [x for v in policies.values() for x in v["mhe_rmse"]]
        return f"{spearmanr(error, [x for v in policies.values() for x in v[column]]).statistic:+.2f}"

    episodes = results["episodes"]
    correlations = "; ".join(
        f"with the {name}: {rank(column, per_episode)} over all {episodes * len(per_episode)} episodes, "
        f"{rank(column, moving)} over the moving masters' {episodes * len(moving)}"
        for name, column in (("min eigenvalue", "window_min_eigenvalue"), ("circular spread", "window_circular_spread"))
    )
    return "\n".join(rows) + (
        f"\n\nMeans over {episodes} episodes per policy (± the 95 % interval); info: the "
        "information the ranges added per slave over an episode; range: the mean range of the heard "
        "pings; contact: the fraction of slave-steps with a range. Spearman's rank correlation of the "
        f"episodes' MHE RMSE {correlations}."
    )


def generalization_table(results: dict) -> str:
    """``bench_generalization.py``'s cases: whether the model trained on each, greedy's and the model's
    MHE RMSE / NEES, their paired difference."""
    rows = ["| case | trained on | greedy | learned | learned − greedy, paired (m) |", "|---|---|---|---|---|"]
    for case, r in results["cases"].items():
        if "skipped" in r:
            rows.append(f"| {case} | | | | skipped: {r['skipped']} |")
            continue
        trained = {True: "yes", False: "no", None: "unknown"}[r["trained"]]
        rows.append(
            f"| {case} | {trained} "
            f"| {r['greedy']:.2f} ± {r['greedy_ci']:.2f} / {r['greedy_nees']:.2f} "
            f"| {r['learned']:.2f} ± {r['learned_ci']:.2f} / {r['learned_nees']:.2f} "
            f"| {r['paired']:+.2f} ± {r['paired_ci']:.2f} ({100 * r['relative']:+.0f} %) |"
        )
    seeds = f"seeds {results['seed']}-{results['seed'] + results['episodes'] - 1}"
    return "\n".join(rows) + (
        f"\n\nMHE RMSE in m (± the 95 % interval) / mean NEES, {results['episodes']} episodes per case ({seeds}), "
        "the same seeds for both."
    )


def learning_table(results: dict) -> str:
    """``bench_learning.py``'s runs: greedy and the best evaluation on the callback's episodes, when
    an evaluation first beat greedy, frames/s, and the final model against greedy on held-out seeds."""
    rows = [
        "| seed | greedy, eval episodes (m) | best evaluation (m) | beats greedy after | frames/s "
        "| held out: learned / greedy (m) | paired (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results["runs"]:
        beat = "never"
        if r["time_to_beat_greedy_s"] is not None:
            beat = f"{r['steps_to_beat_greedy']:,} steps, {r['time_to_beat_greedy_s']:.0f} s"
        final = paired = ""
        if "final_paired" in r:
            final = f"{r['final_learned']:.2f} / {r['final_greedy']:.2f}"
            relative = 100 * r["final_paired"] / r["final_greedy"]
            paired = f"{r['final_paired']:+.2f} ± {r['final_paired_ci']:.2f} ({relative:+.1f} %)"
        rows.append(
            f"| {r['seed']} | {r['greedy_on_eval_episodes']:.2f} | {r['best_eval_mhe_rmse']:.2f} | {beat} "
            f"| {r['frames_per_s']:,.0f} | {final} | {paired} |"
        )
    options = " ".join(results["options"]) or "none: the defaults"
    return "\n".join(rows) + (
        f"\n\n`coop-auv train` options: {options}. Seconds and frames/s are wall clock from the start of the "
        "training, evaluations included, on the machine as loaded then."
    )


def sweep_table(results: dict) -> str:
    """``sweep``'s own Markdown table."""
    return results["markdown"].strip()


def synthetic_table(results: dict) -> str:
    """``examples/estimator_demo.py``'s RMSE / mean NEES of DR, EKF and MHE per synthetic case."""
    lines = ["| case | DR RMSE (m) / NEES | EKF | MHE (N = 6) |", "|---|---|---|---|"]
    for case, r in results["cases"].items():
        cells = (f"{r[k]['rmse']:.1f} / {r[k]['nees']:,.{2 if r[k]['nees'] < 100 else 0}f}" for k in ESTIMATES)
        lines.append(f"| {case} | {' | '.join(cells)} |")
    lo, hi = results["nees_band"]
    return "\n".join(lines) + (
        f"\n\n{results['runs']} Monte Carlo runs of {results['steps']} steps, over the second half; NEES band "
        f"[{lo:.2f}, {hi:.2f}] (the steps of a run are correlated, so the band is a guide)."
    )


def consistency_table(results: dict) -> str:
    """``bench_consistency.py``'s rows: RMSE / mean NEES per world and model, for each master."""
    rows, masters = results["rows"], list(dict.fromkeys(r["master"] for r in results["rows"]))
    cell = {(r["master"], r["world"], r["model"]): r for r in rows}
    head = "| world | model | DR | " + " | ".join(f"{e.upper()} ({m})" for m in masters for e in ("ekf", "mhe")) + " |"
    lines = [head, "|---" * (3 + 2 * len(masters)) + "|"]
    for world, model in dict.fromkeys((r["world"], r["model"]) for r in rows):
        first = cell[masters[0], world, model]
        cells = [
            f"{cell[m, world, model][e]['rmse']:.2f} / {cell[m, world, model][e]['nees']:.1f}"
            for m in masters
            for e in ("ekf", "mhe")
        ]
        dr = f"{first['dr']['rmse']:.2f} / {first['dr']['nees']:.1f}"
        lines.append(f"| {world} | {model} | {dr} | " + " | ".join(cells) + " |")
    lo, hi = results["nees_band"]
    return "\n".join(lines) + (
        f"\n\nRMSE (m) / mean NEES over the second half of {results['episodes']} episodes of 200 steps; "
        f"2 is consistent, and the 95 % band of as many independent samples is [{lo:.2f}, {hi:.2f}]. "
        "`white`: the biases as white covariance and no bias states; `bias`: the default."
    )


def bound_table(results: dict) -> str:
    """``bench_realistic_bound.py``'s rows: RMSE of each estimator against the bias-aware bound."""
    lines = ["| master | world | DR | EKF | MHE | √PCRLB | MHE / √PCRLB | MHE NEES |", "|---" * 8 + "|"]
    for r in results["rows"]:
        lines.append(
            f"| {r['master']} | {r['world']} | {r['dr']:.2f} | {r['ekf']:.2f} | {r['mhe']:.2f} | {r['bound']:.2f} | "
            f"{r['mhe_over_bound']:.2f} | {r['mhe_nees']:.2f} |"
        )
    return "\n".join(lines) + f"\n\nRMSE (m) over the second half of {results['episodes']} episodes of 200 steps."


def env_speed_table(results: dict) -> str:
    """``bench_env.py``'s env-steps/s, estimators on and off, against MPE2; then PPO's frames/s."""
    mpe2, vec, off = (
        results["mpe2_steps_per_s"],
        results["vec_env_steps_per_s"],
        results["vec_env_steps_per_s_no_estimators"],
    )
    single = results["single_env_steps_per_s"]
    lines = ["| env | env-steps/s | estimators off (DR only) | / MPE2 |", "|---|---|---|---|"]
    lines.append(
        f"| `coop_auv_v0.parallel_env()` | {single:,.0f} | {results['single_env_steps_per_s_no_estimators']:,.0f} "
        f"| {single / mpe2:.2f} |"
    )
    lines += [f"| `MasterVecEnv`, B = {b} | {vec[b]:,.0f} | {off[b]:,.0f} | {vec[b] / mpe2:.1f} |" for b in vec]
    lines += [f"| PettingZoo MPE2 `simple_spread`, 4 agents | {mpe2:,.0f} | | 1 |", "", "PPO frames/s:", ""]
    lines += [
        "| envs | `MasterVecEnv` | SB3 `DummyVecEnv` over `MasterEnv`s | zero-cost VecEnv (PPO's ceiling) "
        "| vec / ceiling | vec / Dummy |",
        "|---|---|---|---|---|---|",
    ]
    for n, fps in results["ppo_by_envs"].items():
        lines.append(
            f"| {n} | {fps['vec']:,.0f} | {fps['dummy']:,.0f} | {fps['ceiling']:,.0f} "
            f"| {100 * fps['vec_over_ceiling']:.0f} % | {fps['vec'] / fps['dummy']:.1f}x |"
        )
    memory = results["memory_mib"]
    return "\n".join(lines) + (
        f"\n\nEnv rates: best of three rounds of {results['seconds']:g} s; PPO: best of three interleaved "
        f"`learn({results['ppo_steps']})`. Resident memory over {results['memory_steps']:,} env-steps of "
        f"`MasterVecEnv` (B = 64): {memory['early']:.0f} MiB after a tenth, {memory['end']:.0f} MiB at the end."
    )


def core_speed_table(results: dict) -> str:
    """``bench_core.py``'s env-steps/s of ``EnvCore`` in process CPU time."""
    return (
        "| envs | steps per round | rounds | env-steps/s (CPU time) |\n|---|---|---|---|\n"
        f"| {results['envs']} | {results['steps']} | {results['rounds']} | {results['env_steps_per_s']:,.0f} |"
        "\n\nThe best round after the first (which compiles and loads the kernels)."
    )


def window_speed_table(results: dict) -> str:
    """``bench_estimators.py``'s µs per MHE window problem, fast backend against IPOPT."""
    lines = ["| window | backend | B | µs per problem | speedup vs IPOPT |", "|---|---|---|---|---|"]
    for window in ("white", "bias-aware"):
        r = results[window]
        ipopt = r["ipopt_us_per_solve"]
        lines.append(f"| {window} | IPOPT (`casadi`) | 1 per call | {ipopt:.0f} | 1 |")
        lines += [
            f"| {window} | fast | {b} | {us:.1f} | {ipopt / us:.0f} |" for b, us in r["fast_us_per_problem"].items()
        ]
    active = results["white"]["fast_us_per_problem_active_bounds"]
    lines += [f"| white, range bounds active | fast | {b} | {us:.1f} | |" for b, us in active.items()]
    diffs = (
        f"{results['white']['max_abs_diff']:.0e} (white) and {results['bias-aware']['max_abs_diff']:.0e} (bias-aware)"
    )
    return "\n".join(lines) + (
        f"\n\nBest of {results['repeats']} calls per batch. Largest difference between the backends over "
        f"{results['ipopt_problems']} problems: {diffs}."
    )


def pipeline_speed_table(results: dict) -> str:
    """``bench_pipeline.py``'s µs per ``SlavePipeline.step`` call at each E, with the estimates' digest."""
    lines = ["| E | µs per call | digest |", "|---|---|---|"]
    lines += [f"| {e} | {r['us_per_call']:,.0f} | `{r['digest']}` |" for e, r in results["pipeline_step"].items()]
    return "\n".join(lines) + (
        f"\n\nThe recorded inputs of {results['steps']} env steps, each step's fastest of {results['repeats']} replays."
    )


def policy_speed_table(results: dict) -> str:
    """``bench_policies.py``'s ms per step of each scripted policy, batched against a copy per row."""
    lines = ["| policy | ms per step, batched | ms per step, a copy per row | speedup | same actions |"]
    lines.append("|---|---|---|---|---|")
    for name, r in results["policies"].items():
        same = "yes" if r["identical"] else "**no**"
        lines.append(f"| `{name}` | {r['batched']:.2f} | {r['copies']:.2f} | {r['speedup']:.1f}x | {same} |")
    return "\n".join(lines) + (
        f"\n\n{results['rows']} rows (masters flown side by side), {results['steps']} recorded steps, "
        f"the best of {results['rounds']} interleaved rounds in process CPU time."
    )


def eval_speed_table(results: dict) -> str:
    """``bench_eval.py``'s episodes/s, serial against Ray on 1 and 2 workers."""
    names = {"serial": "serial", "ray_1": "Ray, 1 worker", "ray_2": "Ray, 2 workers"}
    lines = ["| evaluation | episodes/s |", "|---|---|"]
    lines += [f"| {names.get(k, k)} | {rate:.2f} |" for k, rate in results["episodes_per_s"].items()]
    same = "equal to" if results["identical"] else "NOT equal to"
    return "\n".join(lines) + (
        f"\n\n{results['episodes']} episodes of {results['max_cycles']} steps ({', '.join(results['policies'])}); "
        f"Ray's start-up {results['ray_startup_s']:.1f} s apart; the Ray runs' episodes {same} the serial run's."
    )


def rllib_sampling_table(results: dict) -> str:
    """``bench_rllib.py``'s sampling env-steps/s per path and env runners, and SB3's."""
    names = {
        "master": "`--learn master` (`MasterEnvRunner`, `SharedMasterVectorEnv`)",
        "all_batched": "`--learn all` (`BatchedEnvRunner`, `BatchedMultiAgentEnv`)",
        "all_sync": "`--learn all` on RLlib's own `SyncVectorMultiAgentEnv`",
    }
    lines = ["| sampler | envs per runner | env runners | env-steps/s |", "|---|---|---|---|"]
    for path, rates in results["sampling_env_steps_per_s"].items():
        envs = results["envs"] if path == "master" else results["ma_envs"]
        lines += [f"| {names.get(path, path)} | {envs} | {n} | {rate:,.0f} |" for n, rate in rates.items()]
    sb3 = results["sb3_frames_per_s"]
    lines.append(f"| SB3 PPO `collect_rollouts` on `MasterVecEnv`, one process | {results['envs']} | | {sb3:,.0f} |")
    before, after = results["load"]
    load = f"1-minute load average {before:.2f} before and {after:.2f} after"
    return "\n".join(lines) + f"\n\nA multi-agent env step moves every agent once. {load}."


def engines_table(results: dict) -> str:
    """:func:`policy_table`, then each RLlib master's paired MHE difference to each SB3 master (in m
    and in per cent of the SB3 master's mean), and the two engines' means over their seeds."""
    labels = dict(results["labels"])
    errors = {spec: np.asarray(c["mhe_rmse"]) for spec, c in results["per_episode"].items()}
    rllib = [spec for spec in errors if spec.startswith("rllib:")]
    sb3 = [spec for spec in errors if spec.endswith(".zip")]
    rows = ["| | " + " | ".join(f"− {labels[s]}" for s in sb3) + " |", "|---" * (len(sb3) + 1) + "|"]
    rows += [f"| {labels[a]} | " + " | ".join(paired(errors[a], errors[b]) for b in sb3) + " |" for a in rllib]
    means = {name: np.mean([errors[s].mean() for s in specs]) for name, specs in (("RLlib", rllib), ("SB3", sb3))}
    gap = 100 * (means["RLlib"] / means["SB3"] - 1)
    return (
        policy_table(results)
        + "\n\n"
        + "\n".join(rows)
        + (
            f"\n\nThe {len(rllib)} RLlib masters average {means['RLlib']:.2f} m, the {len(sb3)} SB3 masters "
            f"{means['SB3']:.2f} m on the same episodes ({gap:+.1f} %)."
        )
    )


def soak_table(results: dict) -> str:
    """``soak.py``'s parts: env-steps, rate, resident memory, non-finite values, solver fallbacks."""
    lines = [
        "| part | env-steps | env-steps/s | resident MiB (after warm-up → end) | non-finite obs / rewards "
        "| solver fallbacks | check |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, label in (
        ("vec_env", f"`MasterVecEnv`, B = {results['vec_env']['batch']}"),
        ("parallel_env", "`parallel_env`"),
    ):
        r, memory = results[name], results[name]["memory_mib"]
        lines.append(
            f"| {label} | {r['env_steps']:,} | {r['env_steps_per_s']:,.0f} "
            f"| {memory['start']:.0f} → {memory['end']:.0f} ({memory['growth']:+.1%}) "
            f"| {r['nonfinite_observations']} / {r['nonfinite_rewards']} "
            f"| {r['solver_fallbacks']:,} | {'ok' if r['ok'] else 'FAILED'} |"
        )
    return "\n".join(lines) + f"\n\nBoth parts side by side in their own processes, {results['seconds'] / 60:.1f} min."


PAPER = ("reproduce-paper", "--runs", "100")
SWEEP = ("sweep", "--runs", "20")
TRAIN = ("train", "--eval-episodes", "16", "--eval-freq", "100000", "--no-progress")
TRAIN_2M = ("train", "--timesteps", "2000000", "--eval-episodes", "16", "--eval-freq", "200000", "--no-progress")
TRAIN_3M = ("train", "--timesteps", "3000000", "--eval-episodes", "16", "--eval-freq", "250000", "--no-progress")
ERRORS = ("fig5_errors.png", "Fig. 5: RMS error against time, with the bound")
CELLS = ("sweep.png", "EKF and MHE RMSE over the bound, per cell")
TIME = ("error_vs_time.png", "Each policy's slaves' MHE error against time, mean over episodes")
RESIDUAL_BASE = ("--residual", "circle", "--log-std-init", "-1")
RESIDUAL = (*RESIDUAL_BASE, "--gamma", "0.995")  #: the default, spelled out
RESIDUAL_099 = (*RESIDUAL_BASE, "--gamma", "0.99")  #: the default before its discount became 0.995
NO_DRIFT = ("--set", "master_nav_drift=0")  #: the realistic world with a perfect master navigation
TIGHT_CIRCLE = "circle:radius=200"  #: the best circle of a radius screen (150-450 m)
RESIDUAL_R200 = ("--residual", TIGHT_CIRCLE, "--log-std-init", "-1", "--gamma", "0.995")
PLAIN = ("--residual", "none")
#: ranges as good as ranging gets: 5 cm noise, no quantization, loss, outliers or sound-speed error
PERFECT_KNOBS = ("range_sigma=0.05", "range_resolution=0", "loss_near=0", "loss_far=0", "multipath_rate=0")
PERFECT_RANGING = tuple(a for knob in (*PERFECT_KNOBS, "burst_rate=0", "sound_speed_error=0") for a in ("--set", knob))
#: the error budget's worlds, folder: (label, options); the last is the last command's
WORLDS = {
    "realistic": ("realistic", ()),
    "nodrift": ("no master drift", NO_DRIFT),
    "perfect": ("perfect ranging", PERFECT_RANGING),
    "perfect_nodrift": ("perfect ranging, no drift", (*PERFECT_RANGING, *NO_DRIFT)),
}
BUDGET_LEARNED = "{scratch}/residual_s0/model.zip"
BUDGETED = ("greedy", TIGHT_CIRCLE, "stationary", BUDGET_LEARNED)
SB3_NOISE = ("--residual", "circle", "--log-std-init", "0", "--gamma", "0.99")  #: the residual from SB3's noise
NOISE_MODELS = {
    "{scratch}/noise_s0/model.zip": "SB3's initial noise, seed 0",
    "{scratch}/noise_s0/eval/best_model.zip": "its best evaluation (`eval/best_model.zip`)",
    "{scratch}/noise_s1/model.zip": "SB3's initial noise, seed 1",
    "{scratch}/noise_s1/eval/best_model.zip": "seed 1, its best evaluation",
}
HELD_OUT = ("--episodes", "300", "--seed", "1000")
FIRST_100 = ("--episodes", "100", "--seed", "1000")  #: the first 100 held-out seeds
#: the last commit of the greedy planner with a flat range model, no schedule, no biases
GREEDY_BEFORE = "6e27eaa972a8b210a463da2ed7f83079f8193d04"
#: the bias-aware planner, with the same estimators (the gate alone, the drift not estimated)
GREEDY_AFTER = "ee986d7a09bb19a046ef9f9368fea91914b2f502"
RLLIB_DEFAULTS = (
    "4b5d650db3172f8aef2359ec0b77a7082b24debe"  #: the last commit of ``train --engine rllib`` on RLlib's PPO defaults
)
RLLIB_SB3_LIKE = "8f98c568de6ba9d9e2c2e4a09b99118bcdffd29a"  #: the first with SB3's PPO settings (help texts apart)
RLLIB_TRAIN = ("train", "--engine", "rllib", "--learn", "master", "--num-env-runners", "2", "--iterations")
RLLIB_SETTINGS = {
    "rllib:{scratch}/defaults/checkpoint": "RLlib's PPO defaults, 75 x 4000 steps",
    "rllib:{scratch}/sb3like/checkpoint": "SB3's PPO settings, 73 x 4096 steps",
}
#: RLlib's PPO at SB3's budget: 245 iterations of 4096 env steps (1,003,520) on 2 env runners
RLLIB_1M = (*RLLIB_TRAIN, "245")
RLLIB_MODELS = {f"rllib:{{scratch}}/rllib_s{s}/checkpoint": f"RLlib PPO, plain, seed {s}" for s in (0, 1)}
SB3_MODELS = {f"{{scratch}}/ppo_s{s}/model.zip": f"SB3 PPO, plain, seed {s}" for s in (0, 1, 2)}
OTHER_SEEDS = ("--episodes", "300", "--seed", "5000")  #: seeds that took no part in choosing a recipe
LOST = 10.0  #: m, an episode's MHE RMSE above which a slave's filters lost it (docs: Known limitations)
GEOMETRY = ("window_min_eigenvalue", "window_circular_spread", "mhe_rmse")  #: the rank correlations' columns
DIAGNOSED = ("stationary", "circle", "greedy", "{scratch}/residual/model.zip")
DIAGNOSE = (
    (*TRAIN, *RESIDUAL_099, "--seed", "0", "--out", "{scratch}/residual"),
    ("evaluate", "--engine", "batched", "--policies", ",".join(DIAGNOSED), "--episodes", "20", "--seed", "1000"),
)
DIAGNOSTICS = (
    ("error_vs_spread.png", "MHE RMSE against the window's min eigenvalue and circular spread, per episode"),
    ("ping_geometry_polar.png", "The master's broadcast positions seen from each slave at its pings, first episode"),
    ("error_bound_geometry.png", "MHE and EKF error with the bound, the window min eigenvalue, the ping bearings"),
)


def error_budget() -> Experiment:
    """The default's training seed 0, then it, greedy, the tighter circle and ``stationary`` in each
    world of :data:`WORLDS` on the first 100 held-out seeds: what the range errors and the master's
    drift each cost along each policy's paths."""
    evaluate = ("evaluate", "--engine", "batched", "--policies", ",".join(BUDGETED), *FIRST_100)
    *earlier, (_, last) = WORLDS.items()
    worlds = [(*evaluate, *options, "--out", f"{{scratch}}/{folder}") for folder, (_, options) in earlier]
    return Experiment(
        ((*TRAIN, *RESIDUAL, "--seed", "0", "--out", "{scratch}/residual_s0"), *worlds, (*evaluate, *last[1])),
        budget_table,
        labels=((BUDGET_LEARNED, "learned (the default, seed 0)"),),
        earlier=tuple(WORLDS)[:-1],
    )


def learned_masters(
    train: tuple[str, ...],
    options: tuple[str, ...],
    baselines: tuple[str, ...],
    folder: str,
    label: str,
    seeds: int = 3,
    world: tuple[str, ...] = (),
) -> Experiment:
    """``seeds`` training seeds of ``train`` with ``options`` (into ``{scratch}/FOLDER_sS``), then
    their models against ``baselines`` on the held-out seeds, paired with the first baseline;
    ``world``: ``--set`` options of both."""
    models = tuple(f"{{scratch}}/{folder}_s{s}/model.zip" for s in range(seeds))
    return Experiment(
        (
            *(
                (*train, *options, *world, "--seed", str(s), "--out", f"{{scratch}}/{folder}_s{s}")
                for s in range(seeds)
            ),
            ("evaluate", "--engine", "batched", "--policies", ",".join((*baselines, *models)), *world, *HELD_OUT),
        ),
        policy_table,
        (TIME,),
        tuple((m, f"{label}, seed {s}") for s, m in enumerate(models)),
    )


OTHER_RECIPES = {
    "gamma0995": (RESIDUAL, "residual on circle, gamma 0.995 (the default)"),
    "gamma099": (RESIDUAL_099, "residual on circle, gamma 0.99"),
    "greedy": (("--residual", "greedy", "--log-std-init", "-1", "--gamma", "0.995"), "residual on greedy"),
}


def other_seeds(
    train: tuple[str, ...] = TRAIN, recipes: dict[str, tuple[tuple[str, ...], str]] = OTHER_RECIPES
) -> Experiment:
    """Training seeds 0 and 1 of each of ``recipes`` (folder: options, label; by default the default,
    the discount 0.99 and a residual on greedy), against greedy on :data:`OTHER_SEEDS`, with the
    medians and the lost episodes."""
    runs = [(name, s) for name in recipes for s in (0, 1)]
    models = {f"{{scratch}}/{name}_s{s}/model.zip": f"PPO {recipes[name][1]}, seed {s}" for name, s in runs}
    commands = tuple(
        (*train, *recipes[name][0], "--seed", str(s), "--out", f"{{scratch}}/{name}_s{s}") for name, s in runs
    )
    evaluate = ("evaluate", "--engine", "batched", "--policies", ",".join(("greedy", *models)), *OTHER_SEEDS)
    return Experiment((*commands, evaluate), tail_table, (TIME,), tuple(models.items()), ("mhe_rmse",))


EXPERIMENTS: dict[str, Experiment] = {
    "paper": Experiment(
        (PAPER,),
        estimator_table,
        (("fig4_trajectories.png", "Fig. 4: true, DR, EKF and MHE tracks"), ERRORS),
    ),
    "paper_cm": Experiment(((*PAPER, "--set", "range_sigma=0.01"),), estimator_table, (ERRORS,)),
    "paper_circle_1m": Experiment(
        ((*PAPER, "--master", "circle", "--set", "range_sigma=1.0"),), estimator_table, (ERRORS,)
    ),
    "sweep_curved": Experiment((SWEEP,), sweep_table, (CELLS,)),
    "sweep_circle": Experiment(((*SWEEP, "--master", "circle"),), sweep_table, (CELLS,)),
    "estimator_demo": Experiment((("examples/estimator_demo.py",),), synthetic_table),
    "consistency": Experiment((("benchmarks/bench_consistency.py", "--episodes", "8"),), consistency_table),
    "realistic_bound": Experiment((("benchmarks/bench_realistic_bound.py", "--episodes", "8"),), bound_table),
    "bench_env": Experiment((("benchmarks/bench_env.py",),), env_speed_table),  # about 25 minutes
    "bench_core": Experiment((("benchmarks/bench_core.py", "--steps", "20", "--rounds", "3"),), core_speed_table),
    "bench_estimators": Experiment(
        (("benchmarks/bench_estimators.py", "--ipopt-problems", "20", "--repeats", "3"),), window_speed_table
    ),
    "bench_pipeline": Experiment(
        (("benchmarks/bench_pipeline.py", "--steps", "60", "--repeats", "5"),), pipeline_speed_table
    ),
    "bench_learning": Experiment((("benchmarks/bench_learning.py", "--seeds", "0"),), learning_table),
    "bench_policies": Experiment((("benchmarks/bench_policies.py",),), policy_speed_table),
    "bench_eval": Experiment((("benchmarks/bench_eval.py", "--episodes", "20"),), eval_speed_table),
    "bench_rllib": Experiment((("benchmarks/bench_rllib.py", "--budget", "0"),), rllib_sampling_table),
    "soak": Experiment((("benchmarks/soak.py", "--vec-steps", "20000", "--env-steps", "2000"),), soak_table),
    "scripted_masters": Experiment(
        (("evaluate", "--policies", "greedy,circle,abeam,stationary", "--episodes", "300", "--seed", "1000"),),
        policy_table,
        (TIME,),
    ),
    "scripted_drift_off": Experiment(  # the same masters with the drift not estimated (before it was)
        (("evaluate", "--policies", "greedy,circle", *HELD_OUT, "--set", "estimate_master_drift=False"),),
        policy_table,
        (TIME,),
    ),
    "plain_masters": learned_masters(TRAIN, PLAIN, ("greedy",), "ppo", "PPO, plain (`--residual none`)"),
    "rllib_masters": Experiment(  # needs the rllib extra (its own environment); about 40 minutes
        (
            *((*RLLIB_1M, "--seed", str(s), "--out", f"{{scratch}}/rllib_s{s}") for s in (0, 1)),
            *((*TRAIN, *PLAIN, "--seed", str(s), "--out", f"{{scratch}}/ppo_s{s}") for s in (0, 1, 2)),
            ("evaluate", "--engine", "batched", "--policies", ",".join(("greedy", *RLLIB_MODELS, *SB3_MODELS)))
            + HELD_OUT,
        ),
        engines_table,
        (TIME,),
        (*RLLIB_MODELS.items(), *SB3_MODELS.items()),
        ("mhe_rmse",),
    ),
    "greedy_before_after": Experiment(  # the planner before its bias-aware model, from the history
        (
            ("evaluate", "--policies", "greedy", *FIRST_100, "--out", "{scratch}/before"),
            ("evaluate", "--policies", "greedy", *FIRST_100),
        ),
        before_after_table,
        per_episode=("mhe_rmse",),
        at=(GREEDY_BEFORE, GREEDY_AFTER),
        earlier=("before",),
    ),
    "rllib_settings": Experiment(  # needs the rllib extra; RLlib's defaults, from the history, against SB3's settings
        (
            (*RLLIB_TRAIN, "75", "--seed", "0", "--out", "{scratch}/defaults"),
            (*RLLIB_TRAIN, "73", "--seed", "0", "--out", "{scratch}/sb3like"),
            ("evaluate", "--engine", "ray", "--workers", "2", "--policies", ",".join(RLLIB_SETTINGS), *FIRST_100),
        ),
        policy_table,
        labels=tuple(RLLIB_SETTINGS.items()),
        at=(RLLIB_DEFAULTS, RLLIB_SB3_LIKE, RLLIB_SB3_LIKE),
    ),
    "residual_masters": learned_masters(TRAIN, RESIDUAL, ("greedy", "circle"), "residual", "PPO residual on circle"),
    "residual_masters_099": learned_masters(
        TRAIN, RESIDUAL_099, ("greedy", "circle"), "residual", "PPO residual on circle, gamma 0.99"
    ),
    "diagnostics": Experiment(DIAGNOSE, geometry_table, DIAGNOSTICS, ((DIAGNOSED[-1], "learned"),), GEOMETRY),
    "diagnostics_nodrift": Experiment(
        (DIAGNOSE[0], (*DIAGNOSE[1], *NO_DRIFT)),
        geometry_table,
        DIAGNOSTICS,
        ((DIAGNOSED[-1], "learned"),),
        GEOMETRY,
    ),
    "generalization": Experiment(
        (
            (*TRAIN, *RESIDUAL, "--policy", "sets", "--slave-counts", "1,3,6", "--master-counts", "1,2")
            + ("--seed", "0", "--out", "{scratch}/sets"),
            ("benchmarks/bench_generalization.py", "{scratch}/sets/model.zip", "--episodes", "100"),
        ),
        generalization_table,
    ),
    # paired with circle, the base: greedy's episodes on these seeds are scripted_masters'
    "frame_stack_masters": learned_masters(
        TRAIN, (*RESIDUAL, "--frame-stack", "4"), ("circle",), "residual", "PPO residual on circle, 4 frames"
    ),
    "recurrent_masters": learned_masters(  # one seed: RecurrentPPO takes about three times the CPU
        TRAIN, (*RESIDUAL, "--algo", "recurrentppo"), ("circle",), "residual", "RecurrentPPO residual on circle", 1
    ),
    "other_seeds": other_seeds(),
    "other_seeds_3m": other_seeds(TRAIN_3M, {"gamma099": (RESIDUAL_099, "residual on circle, 3M steps, gamma 0.99")}),
    "other_seeds_default": other_seeds(TRAIN, {"gamma0995": OTHER_RECIPES["gamma0995"]}),  # with the drift estimated
    "residual_sb3_noise": Experiment(  # the residual from SB3's initial noise: its final and best models
        (
            *((*TRAIN, *SB3_NOISE, "--seed", str(s), "--out", f"{{scratch}}/noise_s{s}") for s in (0, 1)),
            ("evaluate", "--engine", "batched", "--policies", ",".join(("greedy", *NOISE_MODELS)), *HELD_OUT),
        ),
        policy_table,
        (),
        tuple((m, label) for m, label in NOISE_MODELS.items()),
    ),
    "residual_masters_2m": learned_masters(
        TRAIN_2M, RESIDUAL, ("greedy", "circle"), "residual", "PPO residual on circle, 2M steps"
    ),
    "residual_masters_3m": learned_masters(  # about 18 minutes on one core per training run
        TRAIN_3M, RESIDUAL, ("greedy", "circle"), "residual", "PPO residual on circle, 3M steps"
    ),
    "residual_masters_3m_099": learned_masters(
        TRAIN_3M, RESIDUAL_099, ("greedy", "circle"), "residual", "PPO residual on circle, 3M steps, gamma 0.99"
    ),
    "residual_masters_nodrift": learned_masters(  # the world without the floor the master's drift sets
        TRAIN, RESIDUAL, ("greedy", "circle"), "residual", "PPO residual on circle", world=NO_DRIFT
    ),
    "error_budget": error_budget(),  # about 30 minutes beside another job
    "residual_masters_r200": learned_masters(  # the tighter orbit: a better base than the default 300 m
        TRAIN, RESIDUAL_R200, ("greedy", TIGHT_CIRCLE, "circle"), "residual_r200", "PPO residual on circle at 200 m"
    ),
}


def commit() -> str:
    """The checkout's short commit, ``+`` if tracked files that can change a result (outside the
    documentation) differ from it."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    status = ["git", "status", "--porcelain", "-uno", "--", ".", ":!docs", ":!README.md"]
    dirty = subprocess.run(status, cwd=ROOT, capture_output=True, text=True)
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def shown(command: str) -> str:
    """A command as a user types it: ``benchmarks/X.py ...`` runs on python, the rest on ``coop-auv``."""
    return f"python {command}" if command.split()[0].endswith(".py") else f"coop-auv {command}"


def execute(command: list[str], where: Path = ROOT) -> tuple[str, float]:
    """Run one command from the checkout ``where`` (its code first on the path); its standard
    output, printed when it ends, and its wall-clock seconds."""
    python = [sys.executable] if command[0].endswith(".py") else [sys.executable, "-m", "agents.cli"]
    print(shown(" ".join(command)), flush=True)
    path = os.pathsep.join(filter(None, (str(where), os.environ.get("PYTHONPATH"))))
    start = time.perf_counter()
    done = subprocess.run(
        [*python, *command],
        cwd=where,
        env=os.environ | {"PYTHONPATH": path},
        check=True,
        stdout=subprocess.PIPE,
        text=True,
    )
    print(done.stdout, end="", flush=True)
    return done.stdout, time.perf_counter() - start


@contextmanager
def checkouts(commits: set[str], scratch: str) -> Iterator[dict[str, Path]]:
    """A detached worktree of each of ``commits`` under ``scratch`` (``""``: the checkout itself),
    removed at the end."""
    trees, added = {c: Path(scratch) / f"at_{c[:12]}" for c in commits if c}, []
    try:
        for c, tree in trees.items():
            subprocess.run(["git", "worktree", "add", "-q", "--detach", str(tree), c], cwd=ROOT, check=True)
            added.append(tree)
        yield trees | {"": ROOT}
    finally:
        for tree in added:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, check=False)


def evaluation(out: Path, scratch: str, per_episode: tuple[str, ...]) -> dict:
    """An ``evaluate`` folder's summaries per policy, its episode count and the ``per_episode``
    columns of ``episodes.csv`` per policy (``scratch`` written as ``RUN``)."""
    policies = json.loads((out / "results.json").read_text())
    results = {"policies": {spec.replace(scratch, "RUN"): r for spec, r in policies.items()}}
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    results["episodes"] = len({row["episode"] for row in rows})
    if per_episode:
        results["per_episode"] = {
            spec.replace(scratch, "RUN"): {
                c: [float(row[c]) for row in rows if row["policy"] == spec] for c in per_episode
            }
            for spec in policies
        }
    return results


def stages(commands: list[list[str]]) -> list[list[int]]:
    """The indices of ``commands`` in the order they may run: the trainings (each into its own
    folder, independent), then the rest (which may read their models), each stage in order."""
    trains = [i for i, c in enumerate(commands) if c[0] == "train"]
    return [stage for stage in (trains, [i for i in range(len(commands)) if i not in trains]) if stage]


def run(name: str, experiment: Experiment, jobs: int = 1) -> dict:
    """Run ``experiment``'s commands, the ones before the last ``jobs`` at a time (:func:`stages`),
    each at its commit; its results with their provenance, figures copied.

    A benchmark script's results are the JSON object of its last line; a command's, the files of
    its ``--out`` folder."""
    at = experiment.pins
    with tempfile.TemporaryDirectory() as scratch, checkouts(set(at), scratch) as trees:
        out = Path(scratch) / "out"
        commands = [[a.replace("{scratch}", scratch) for a in c] for c in experiment.commands]
        script = commands[-1][0].endswith(".py")
        if not script:
            commands[-1] += ["--out", str(out)]
        earlier: list[tuple[str, float]] = [("", 0.0)] * (len(commands) - 1)
        with ThreadPoolExecutor(jobs) as pool:  # raises the first that failed
            for stage in stages(commands[:-1]):
                ran = pool.map(execute, [commands[i] for i in stage], [trees[at[i]] for i in stage])
                for i, done in zip(stage, ran):
                    earlier[i] = done
        last, seconds = execute(commands[-1], trees[at[-1]])
        if script:
            results = json.loads(last.strip().splitlines()[-1].replace(scratch, "RUN"))
        elif (out / "sweep.md").exists():
            results = {"markdown": (out / "sweep.md").read_text()}
        elif commands[-1][0] == "evaluate":
            results = evaluation(out, scratch, experiment.per_episode)
        else:
            results = json.loads((out / "results.json").read_text())
        if experiment.earlier:
            results["earlier"] = {
                folder: evaluation(Path(scratch) / folder, scratch, experiment.per_episode)
                for folder in experiment.earlier
            }
        for figure, _ in experiment.figures:
            shutil.copyfile(out / figure, RESULTS / f"{name}_{figure}")
    typed = [" ".join(c).replace(f" --out {out}", "").replace(scratch, "RUN") for c in commands]
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    labels = [(spec.replace("{scratch}", "RUN"), label) for spec, label in experiment.labels]
    provenance = {"commands": typed, "at": list(at), "commit": commit(), "date": date, "labels": labels}
    return results | provenance | {"seconds": [round(t, 1) for _, t in earlier] + [round(seconds, 1)]}


def typed_commands(results: dict) -> str:
    """The commands as a user runs them, each after a ``git switch`` to its commit where it changes."""
    at = results.get("at") or [""] * len(results["commands"])
    lines, here = [], None if any(at) else ""
    for command, pin in zip(results["commands"], at):
        if pin != here:
            lines.append(f"git switch --detach {pin or results['commit'].rstrip('+')}")
            here = pin
        lines.append(shown(command))
    return "\n".join(lines)


def render(name: str, experiment: Experiment, results: dict) -> str:
    commands = typed_commands(results)
    figures = "".join(f"\n![{caption}](results/{name}_{f})\n" for f, caption in experiment.figures)
    return (
        f"{experiment.table(results)}\n\nProduced by `python docs/make_results.py {name}` at commit "
        f"{results['commit']} on {results['date']}, which ran:\n\n```bash\n{commands}\n```\n{figures}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"experiments (default: all): {', '.join(EXPERIMENTS)}")
    parser.add_argument("--list", action="store_true", help="list the experiments and their commands")
    parser.add_argument(
        "--render", action="store_true", help="rewrite the pages from the kept results only (default: every kept one)"
    )
    parser.add_argument("--jobs", type=int, default=1, help="commands before the last run this many at a time")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.exit(2, f"make_results.py: error: --jobs must be at least 1, got {args.jobs}\n")
    unknown = [n for n in args.names if n not in EXPERIMENTS]
    if unknown:
        allowed = ", ".join(EXPERIMENTS)
        parser.exit(2, f"make_results.py: error: unknown experiment {unknown[0]!r}; allowed: {allowed}\n")
    if args.list:
        for name, experiment in EXPERIMENTS.items():
            pinned = zip(experiment.commands, experiment.pins)
            print(
                name,
                *(f"\n  {shown(' '.join(c))}" + (f" (at {pin[:7]})" if pin else "") for c, pin in pinned),
            )
        return
    names = args.names or list(EXPERIMENTS)
    if args.render:  # named: each must be kept; all: those kept
        unkept = [n for n in names if not (RESULTS / f"{n}.json").is_file()]
        if unkept and args.names:
            parser.exit(2, f"make_results.py: error: --render: no kept result of {unkept[0]!r}; run it first\n")
        names = [n for n in names if n not in unkept]
    RESULTS.mkdir(exist_ok=True)
    for name in names:
        experiment, kept = EXPERIMENTS[name], RESULTS / f"{name}.json"
        if not args.render:
            kept.write_text(json.dumps(run(name, experiment, args.jobs), indent=1) + "\n")
        (RESULTS / f"{name}.md").write_text(render(name, experiment, json.loads(kept.read_text())))
        print(f"wrote {RESULTS / name}.md")


if __name__ == "__main__":
    main()
