"""The documentation: its code runs, its generated tables follow the code, its results are the generator's."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.cli import COMMANDS
from coop_auv_env.config import OVERRIDE_KEYS, make_config

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CODE = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


hooks, make_results = load("hooks"), load("make_results")


@pytest.mark.parametrize("page", ["README.md", "docs/getting-started.md", "docs/environment.md", "docs/estimators.md"])
def test_python_blocks_run(page):
    blocks = CODE.findall((ROOT / page).read_text())
    assert blocks, f"{page} has no python block"
    for block in blocks:
        exec(compile(block, page, "exec"), {"__name__": "__docs__"})


def test_readme_commands_are_the_cli_commands():
    rows = re.findall(r"^\| `coop-auv ([\w-]+)` \| (.*) \|$", (ROOT / "README.md").read_text(), re.MULTILINE)
    assert rows == [(name, text) for name, (_, text) in COMMANDS.items()]


def test_config_table_has_every_key_with_both_presets():
    rows = hooks.config_table().splitlines()[2:]
    assert [re.match(r"\| `(\w+)` \|", row).group(1) for row in rows] == list(OVERRIDE_KEYS)
    range_sigma = next(r for r in rows if r.startswith("| `range_sigma` |"))
    cells = [c.strip() for c in range_sigma.strip("|").split("|")]
    realistic, paper = make_config("realistic").acoustic.range_sigma, make_config("paper").acoustic.range_sigma
    assert cells[1:3] == [f"`{realistic:g}`", f"`{paper:g}`"] and realistic != paper
    assert cells[4] == "m, Gaussian range noise"  # the field's comment in config.py


def test_field_comments_read_the_source():
    from coop_auv_env.config import VehicleLimits

    source = Path(sys.modules["coop_auv_env.config"].__file__).read_text()
    line = next(t for t in source.splitlines() if t.strip().startswith("min_speed:"))
    assert hooks.field_comments(VehicleLimits)["min_speed"] == line.split("#:")[1].strip()


def test_env_sections_and_unknown_markers():
    assert "| master | 0 | speed command" in hooks.env_section("Action space")
    assert ":func:" not in hooks.env_section("Observation space")
    with pytest.raises(ValueError, match="no section 'Nope'"):
        hooks.env_section("Nope")
    with pytest.raises(ValueError, match="unknown table 'nope'"):
        hooks.on_page_markdown("text\n<!-- generated: nope -->\n")


def test_every_generated_marker_of_the_pages_resolves():
    markers = [m.group("name") for page in DOCS.glob("*.md") for m in hooks.MARKER.finditer(page.read_text())]
    assert "config" in markers and "env:Infos" in markers
    for name in markers:
        assert hooks.generated(name).strip()


@pytest.mark.parametrize("name", sorted(make_results.EXPERIMENTS))
def test_result_pages_are_the_generator_output(name):
    """Every included results page is what ``make_results.py --render`` writes from its kept results."""
    kept = DOCS / "results" / f"{name}.json"
    if not kept.exists():
        for page in DOCS.glob("*.md"):
            assert f'"results/{name}.md"' not in page.read_text(), f"{name} is included in {page.name} but not kept"
        return
    page = make_results.render(name, make_results.EXPERIMENTS[name], json.loads(kept.read_text()))
    assert (DOCS / "results" / f"{name}.md").read_text() == page
    for figure, _ in make_results.EXPERIMENTS[name].figures:
        assert (DOCS / "results" / f"{name}_{figure}").stat().st_size > 0


def test_render_refuses_an_experiment_never_run_and_renders_all_kept_ones(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(make_results, "RESULTS", tmp_path)
    (tmp_path / "soak.json").write_text((DOCS / "results" / "soak.json").read_text())
    make_results.main(["--render"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["soak.json", "soak.md"]
    with pytest.raises(SystemExit) as exit_info:
        make_results.main(["--render", "soak", "consistency"])
    assert exit_info.value.code == 2
    assert "--render: no kept result of 'consistency'; run it first" in capsys.readouterr().err


def test_every_results_include_is_an_experiment():
    included = {
        m for page in DOCS.glob("*.md") for m in re.findall(r'^--8<-- "results/(\w+)\.md"$', page.read_text(), re.M)
    }
    assert {"consistency", "bench_estimators"} <= included <= set(make_results.EXPERIMENTS)


def test_eval_speed_table_renders_the_scripts_json():
    """``bench_eval.py``'s renderer on a hand-made dict shaped like its last line (the script needs Ray)."""
    results = {
        "episodes": 40,
        "max_cycles": 200,
        "policies": ["stationary", "greedy"],
        "episodes_per_s": {"serial": 1.79, "ray_1": 1.35, "ray_2": 1.48},
        "ray_startup_s": 4.2,
        "identical": True,
    }
    table = make_results.eval_speed_table(results)
    assert "| serial | 1.79 |" in table and "| Ray, 2 workers | 1.48 |" in table
    assert "40 episodes of 200 steps (stationary, greedy); Ray's start-up 4.2 s apart" in table
    assert "NOT" in make_results.eval_speed_table(results | {"identical": False})


def test_tail_table_counts_the_lost_episodes_and_their_share():
    """Medians and the episodes above 10 m, from per-episode errors made by hand."""
    summary = {"mhe_rmse": 4.0, "mhe_rmse_ci": 0.1, "mhe_nees": 1.7, "ekf_rmse": 4.0, "ekf_nees": 1.7}
    summary |= {"dr_rmse": 18.0, "contact_fraction": 0.8, "distance_travelled": 7000.0}
    summary |= {"mhe_rmse_minus_first": -0.2, "mhe_rmse_minus_first_ci": 0.1, "mhe_nees_lo": 1.9, "mhe_nees_hi": 2.1}
    results = {
        "labels": [["RUN/a/model.zip", "learned"]],
        "episodes": 4,
        "policies": {"greedy": summary, "RUN/a/model.zip": summary},
        "per_episode": {"greedy": {"mhe_rmse": [3.0, 5.0, 4.0, 40.0]}, "RUN/a/model.zip": {"mhe_rmse": [1, 2, 3, 4]}},
    }
    table = make_results.tail_table(results)
    assert "| greedy | 4.50 | 1 | 10.00 |" in table and "| learned | 2.50 | 0 | 0.00 |" in table
    assert table.startswith(make_results.policy_table(results))


def test_policy_speed_table_renders_the_scripts_json():
    """``bench_policies.py``'s renderer on a hand-made dict shaped like its last line."""
    policies = {
        "circle": {"batched": 0.46, "copies": 21.2, "speedup": 46.1, "identical": True},
        "greedy": {"batched": 28.6, "copies": 185.8, "speedup": 6.5, "identical": False},
    }
    table = make_results.policy_speed_table({"rows": 64, "steps": 20, "rounds": 3, "policies": policies})
    assert "| `circle` | 0.46 | 21.20 | 46.1x | yes |" in table
    assert "| `greedy` | 28.60 | 185.80 | 6.5x | **no** |" in table
    assert "64 rows (masters flown side by side), 20 recorded steps, the best of 3" in table


def test_rllib_sampling_table_renders_the_scripts_json():
    """``bench_rllib.py``'s renderer on a hand-made dict shaped like its last line (the script needs Ray)."""
    results = {
        "commit": "4b5d650",
        "date": "2026-12-16 10:00 UTC",
        "cpus": 2,
        "envs": 64,
        "ma_envs": 16,
        "sampling_env_steps_per_s": {"master": {"1": 3633.2, "2": 4766.4}, "all_batched": {"1": 387.0, "2": 593.4}},
        "sb3_frames_per_s": 3734.0,
        "load": [0.33, 0.91],
    }
    table = make_results.rllib_sampling_table(results)
    master = "| `--learn master` (`MasterEnvRunner`, `SharedMasterVectorEnv`) | 64 |"
    assert f"{master} 1 | 3,633 |" in table and f"{master} 2 | 4,766 |" in table
    assert "| `--learn all` (`BatchedEnvRunner`, `BatchedMultiAgentEnv`) | 16 | 2 | 593 |" in table
    assert "| SB3 PPO `collect_rollouts` on `MasterVecEnv`, one process | 64 | | 3,734 |" in table
    assert "load average 0.33 before and 0.91 after" in table


def test_env_speed_table_renders_the_scripts_json():
    """``bench_env.py``'s renderer on a hand-made dict shaped like its last line (the script runs for minutes)."""
    rates = {"vec": 4644.0, "dummy": 1060.0, "ceiling": 10892.0, "vec_over_ceiling": 4644.0 / 10892.0}
    results = {
        "single_env_steps_per_s": 1650.0,
        "single_env_steps_per_s_no_estimators": 2220.0,
        "vec_env_steps_per_s": {"16": 17448.0, "64": 33063.0, "256": 45619.0},
        "vec_env_steps_per_s_no_estimators": {"16": 25046.0, "64": 56177.0, "256": 89629.0},
        "mpe2_steps_per_s": 2405.0,
        "ppo_by_envs": {"16": rates},
        "memory_mib": {"early": 627.2, "end": 627.4},
        "memory_steps": 100000,
        "seconds": 3.0,
        "ppo_steps": 8192,
    }
    table = make_results.env_speed_table(results)
    assert "| `coop_auv_v0.parallel_env()` | 1,650 | 2,220 | 0.69 |" in table
    assert "| `MasterVecEnv`, B = 256 | 45,619 | 89,629 | 19.0 |" in table
    assert "| 16 | 4,644 | 1,060 | 10,892 | 43 % | 4.4x |" in table
    assert "100,000 env-steps" in table and "627 MiB after a tenth, 627 MiB at the end" in table


def test_jobs_run_the_commands_before_the_last_side_by_side(tmp_path):
    """With ``--jobs 2`` the two first commands run at once: one writes into a pipe that the other
    reads, which blocks until both are open (one after the other, the writer would fail after 60
    s); the last command runs after both."""
    pipe, script = tmp_path / "pipe", tmp_path / "pipe.py"
    os.mkfifo(pipe)
    script.write_text(
        "import json, signal, sys\n"
        "signal.alarm(60)\n"
        "if sys.argv[1] == 'write':\n"
        "    open(sys.argv[2], 'w').write('met')\n"
        "elif sys.argv[1] == 'read':\n"
        "    open(sys.argv[3], 'w').write(open(sys.argv[2]).read())\n"
        "else:\n"
        "    print(json.dumps({'heard': open(sys.argv[2]).read()}))\n"
    )
    experiment = make_results.Experiment(
        (
            (str(script), "write", str(pipe)),
            (str(script), "read", str(pipe), "{scratch}/heard"),
            (str(script), "show", "{scratch}/heard"),
        ),
        lambda results: "",
    )
    results = make_results.run("pipe", experiment, jobs=2)
    assert results["heard"] == "met"
    assert results["commands"][1] == f"{script} read {pipe} RUN/heard"


WHERE = (  # a command that reports the commit it runs at and where it imports the project from
    "import json, os, subprocess, sys\n"
    "import agents\n"
    "head = subprocess.run(['git', 'rev-parse', 'HEAD'], capture_output=True, text=True).stdout.strip()\n"
    "found = {'head': head, 'imports': agents.__file__.startswith(os.getcwd() + os.sep)}\n"
    "if sys.argv[1:] == ['fail']:\n"
    "    sys.exit(1)\n"
    "if sys.argv[1:]:\n"
    "    open(sys.argv[1], 'w').write(json.dumps(found))\n"
    "else:\n"
    "    print(json.dumps(found | {'before': json.load(open(os.environ['BEFORE']))}))\n"
)


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def test_a_pinned_command_runs_in_a_worktree_of_its_commit(tmp_path, monkeypatch):
    """A command ``at`` the parent commit runs from a checkout of it and imports the project from
    there, the next one from the checkout; the worktree is gone afterwards."""
    parent, script, before = git("rev-parse", "HEAD~1"), tmp_path / "where.py", tmp_path / "before.json"
    script.write_text(WHERE)
    experiment = make_results.Experiment(((str(script), str(before)), (str(script),)), str, at=(parent, ""))
    monkeypatch.setenv("BEFORE", str(before))
    results = make_results.run("where", experiment)
    assert results["before"] == {"head": parent, "imports": True}
    assert results["head"].startswith(results["commit"].rstrip("+")) and results["imports"]
    assert f"at_{parent[:12]}" not in git("worktree", "list")
    assert len(results["seconds"]) == 2


def test_a_pinned_command_that_fails_leaves_no_worktree(tmp_path):
    parent, script = git("rev-parse", "HEAD~1"), tmp_path / "where.py"
    script.write_text(WHERE)
    experiment = make_results.Experiment(((str(script), "fail"), (str(script),)), str, at=(parent, ""))
    with pytest.raises(subprocess.CalledProcessError):
        make_results.run("where", experiment)
    assert f"at_{parent[:12]}" not in git("worktree", "list")


def test_typed_commands_switch_to_each_commands_commit():
    """Once any command is pinned, every change of commit is a switch, the checkout's included."""
    results = {"commands": ["a.py", "evaluate x", "b.py"], "at": ["", "f" * 40, "f" * 40], "commit": "abc1234+"}
    assert make_results.typed_commands(results).splitlines() == [
        "git switch --detach abc1234",
        "python a.py",
        f"git switch --detach {'f' * 40}",
        "coop-auv evaluate x",
        "python b.py",
    ]
    assert make_results.typed_commands({"commands": ["a.py"], "commit": "abc1234"}) == "python a.py"


def test_an_experiment_needs_one_commit_per_command_and_its_earlier_folders_written():
    with pytest.raises(ValueError, match=r"at: one commit per command \(2\), got 1"):
        make_results.Experiment((("a",), ("b",)), str, at=("6e27eaa",))
    train = ("train", "--out", "{scratch}/before")  # writes a model, not an evaluation
    with pytest.raises(ValueError, match=r"no earlier evaluate command writes \{scratch\}/before"):
        make_results.Experiment((train, ("evaluate",)), str, earlier=("before",))
    last = ("evaluate", "--out", "{scratch}/before")  # the last command's --out is the generator's own
    with pytest.raises(ValueError, match=r"no earlier evaluate command writes \{scratch\}/before"):
        make_results.Experiment((train, last), str, earlier=("before",))
    make_results.Experiment((last, ("evaluate",)), str, earlier=("before",))  # written by an earlier evaluate


def test_trainings_run_before_the_commands_that_may_read_their_models():
    commands = [["evaluate", "a"], ["train", "b"], ["python", "c.py"], ["train", "d"]]
    assert make_results.stages(commands) == [[1, 3], [0, 2]]
    assert make_results.stages([["evaluate"]]) == [[0]]
    assert make_results.stages([]) == []


def test_before_after_table_pairs_the_two_commits_episodes():
    """The paired difference of the two evaluations' per-episode errors, computed here by hand."""
    summary = {"mhe_rmse": 4.0, "mhe_rmse_ci": 0.1, "mhe_nees": 1.7, "ekf_rmse": 4.0, "ekf_nees": 1.7}
    summary |= {"dr_rmse": 18.0, "contact_fraction": 0.8, "distance_travelled": 7000.0}
    summary |= {"mhe_nees_lo": 1.9, "mhe_nees_hi": 2.1}
    before = {"policies": {"greedy": summary}, "episodes": 3, "per_episode": {"greedy": {"mhe_rmse": [4.0, 5.0, 3.0]}}}
    after = {"policies": {"greedy": summary}, "episodes": 3, "per_episode": {"greedy": {"mhe_rmse": [3.0, 4.5, 2.5]}}}
    table = make_results.before_after_table(after | {"earlier": {"before": before}, "at": ["aaaaaaa", "bbbbbbb"]})
    diff = [-1.0, -0.5, -0.5]  # after minus before; sd 0.2887, 1.96 sd / sqrt(3) = 0.33; -0.67 / 4.0 = -16.7 %
    assert np.isclose(np.mean(diff), -2 / 3)
    assert "| greedy at commit aaaaaaa | 4.00 ± 0.10 / 1.70 |" in table
    assert table.splitlines()[3].endswith("| -0.67 ± 0.33 (-16.7 %) |")


def test_budget_table_puts_each_world_in_its_column():
    """Each policy's MHE RMSE (NEES) / bound in each world of ``WORLDS``, in the order of the
    worlds' labels, and the distance of the first world."""
    worlds = [
        {"policies": {"greedy": {"mhe_rmse": 4.0 - w, "mhe_nees": 2.0 + w / 10, "pcrlb_rmse": 3.5 - w}}}
        for w in range(4)
    ]
    for w, world in enumerate(worlds):
        world["policies"]["greedy"]["distance_travelled"] = 7000.0 + w
    results = worlds[-1] | {"episodes": 2, "labels": [], "earlier": dict(zip(make_results.WORLDS, worlds[:-1]))}
    header, _, row = make_results.budget_table(results).splitlines()[:3]
    columns = "realistic | no master drift | perfect ranging | perfect ranging, no drift"
    assert header == f"| policy | distance (km) | {columns} |"
    assert (
        row == "| greedy | 7.00 | 4.00 (2.00) / 3.50 | 3.00 (2.10) / 2.50 | 2.00 (2.20) / 1.50 | 1.00 (2.30) / 0.50 |"
    )


def test_engines_table_pairs_each_rllib_master_with_each_sb3_master():
    """Each RLlib master minus each SB3 master, per episode, and the engines' means, by hand."""
    summary = {"mhe_rmse": 4.0, "mhe_rmse_ci": 0.1, "mhe_nees": 1.7, "ekf_rmse": 4.0, "ekf_nees": 1.7}
    summary |= {"dr_rmse": 18.0, "contact_fraction": 0.8, "distance_travelled": 7000.0}
    summary |= {"mhe_rmse_minus_first": 0.0, "mhe_rmse_minus_first_ci": 0.0, "mhe_nees_lo": 1.9, "mhe_nees_hi": 2.1}
    specs = {"greedy": [1, 1], "rllib:RUN/r/checkpoint": [5, 3], "RUN/a/model.zip": [4, 4], "RUN/b/model.zip": [2, 2]}
    results = {
        "labels": [["rllib:RUN/r/checkpoint", "R"], ["RUN/a/model.zip", "A"], ["RUN/b/model.zip", "B"]],
        "episodes": 2,
        "policies": dict.fromkeys(specs, summary),
        "per_episode": {spec: {"mhe_rmse": errors} for spec, errors in specs.items()},
    }
    table = make_results.engines_table(results)
    # R - A: [1, -1], mean 0, sd sqrt(2): 1.96 sqrt(2) / sqrt(2) = 1.96; R - B: [3, 1], mean 2 (+100 %), ci 1.96
    assert "| R | +0.00 ± 1.96 (+0.0 %) | +2.00 ± 1.96 (+100.0 %) |" in table
    assert "The 1 RLlib masters average 4.00 m, the 2 SB3 masters 3.00 m on the same episodes (+33.3 %)." in table


def test_geometry_table_ranks_the_episodes():
    """``geometry_table`` on a hand-made evaluation: the rank correlations, over all episodes and
    over the moving masters', are Spearman's of the kept per-episode columns, computed here by hand."""
    metrics = {
        "mhe_rmse": 4.0,
        "mhe_rmse_ci": 0.5,
        "pcrlb_rmse": 3.0,
        "window_min_eigenvalue": 0.02,
        "window_circular_spread": 0.007,
        "mean_ping_range": 550.0,
        "information_per_slave": 18.6,
        "contact_fraction": 0.87,
        "distance_travelled": 7480.0,
    }
    per_episode = {  # errors fall as the eigenvalue rises, except one swap; the spread is the reverse
        "stationary": {
            "mhe_rmse": [12.0, 11.0],
            "window_min_eigenvalue": [0.007, 0.008],
            "window_circular_spread": [3, 4],
        },
        "circle": {"mhe_rmse": [4.0, 3.0], "window_min_eigenvalue": [0.02, 0.03], "window_circular_spread": [2, 1]},
        "RUN/m.zip": {"mhe_rmse": [5.0, 3.5], "window_min_eigenvalue": [0.01, 0.04], "window_circular_spread": [5, 6]},
    }
    results = {
        "policies": {spec: metrics for spec in per_episode},
        "per_episode": per_episode,
        "episodes": 2,
        "labels": [["RUN/m.zip", "learned"]],
    }
    table = make_results.geometry_table(results)
    assert "| learned | 4.00 ± 0.50 | 3.00 | 0.0200 | 0.0070 | 550 | 18.6 | 0.87 | 7.48 |" in table
    # all 6: errors 12 11 4 3 5 3.5 rank 6 5 3 1 4 2; eigenvalues rank 1 2 4 5 3 6: d² = 25+9+1+16+1+16 = 68
    # rho = 1 - 6 * 68 / (6 * 35) = -0.94; the moving 4: errors rank 3 1 4 2, eigenvalues 2 3 1 4: d² = 1+4+9+4
    assert "with the min eigenvalue: -0.94 over all 6 episodes, -0.80 over the moving masters' 4" in table
    # spreads 3 4 2 1 5 6 rank 3 4 2 1 5 6: d² = 9+1+1+0+1+16 = 28, rho = 0.20; moving: 2 1 3 4, d² = 1+0+1+4
    assert "with the circular spread: +0.20 over all 6 episodes, +0.40 over the moving masters' 4" in table


def test_generalization_table_renders_the_scripts_json():
    """``bench_generalization.py``'s renderer on a hand-made dict shaped like its last line."""
    row = {"greedy": 4.46, "greedy_ci": 0.42, "greedy_nees": 1.62, "learned": 4.14, "learned_ci": 0.3}
    row |= {"learned_nees": 1.6, "paired": -0.31, "paired_ci": 0.31, "relative": -0.31 / 4.46, "trained": True}
    unseen = row | {"trained": False}
    cases = {"lawnmower, S=3, M=1 (default)": row, "lawnmower, S=2, M=1": unseen}
    cases |= {"lawnmower, S=6, M=1": {"skipped": "an mlp flies 3 slaves"}}
    table = make_results.generalization_table({"model": "RUN/m.zip", "episodes": 20, "seed": 1000, "cases": cases})
    assert (
        "| lawnmower, S=3, M=1 (default) | yes | 4.46 ± 0.42 / 1.62 | 4.14 ± 0.30 / 1.60 | -0.31 ± 0.31 (-7 %) |"
        in table
    )
    assert "| lawnmower, S=2, M=1 | no | 4.46" in table
    assert "| lawnmower, S=6, M=1 | | | | skipped: an mlp flies 3 slaves |" in table
    assert "20 episodes per case (seeds 1000-1019)" in table


def test_learning_table_renders_the_scripts_json():
    """``bench_learning.py``'s renderer on a hand-made dict shaped like its last line: a run that beat
    greedy and one that never did."""
    beat = {"seed": 0, "greedy_on_eval_episodes": 3.92, "best_eval_mhe_rmse": 3.61, "time_to_beat_greedy_s": 1234.0}
    beat |= {"steps_to_beat_greedy": 600000, "frames_per_s": 1510.0, "final_greedy": 4.0, "final_learned": 3.6}
    beat |= {"final_paired": -0.4, "final_paired_ci": 0.1}
    never = beat | {"seed": 1, "time_to_beat_greedy_s": None, "steps_to_beat_greedy": None}
    table = make_results.learning_table({"options": [], "runs": [beat, never]})
    assert "| 0 | 3.92 | 3.61 | 600,000 steps, 1234 s | 1,510 | 3.60 / 4.00 | -0.40 ± 0.10 (-10.0 %) |" in table
    assert "| 1 | 3.92 | 3.61 | never |" in table and "options: none: the defaults" in table
