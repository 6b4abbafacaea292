"""Every example runs end to end on a tiny budget (they are documentation: they must not rot)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
OPTIONAL = {"train_torchrl.py": "torchrl"}  #: examples of an optional extra: the package they need


def arguments(tmp_path: Path) -> dict[str, list[str]]:
    return {
        "quickstart.py": ["--steps", "5"],
        "estimator_demo.py": ["--runs", "2", "--steps", "12"],
        "cleanrl_ppo.py": ["--total-timesteps", "64", "--num-envs", "2", "--num-steps", "16", "--max-cycles", "8"]
        + ["--num-minibatches", "2", "--update-epochs", "2"],
        "consistency.py": ["--episodes", "1", "--steps", "8"],
        "reproduce_paper.py": ["--runs", "2", "--steps", "12", "--out", str(tmp_path / "paper")],
        "train_master.py": ["--timesteps", "512", "--n-envs", "2", "--max-cycles", "8", "--out", str(tmp_path)],
        "evaluate_master.py": ["--episodes", "1", "--max-cycles", "5", "--policies", "stationary,greedy"],
        "train_torchrl.py": ["--iterations", "2", "--frames-per-batch", "16", "--epochs", "1", "--max-cycles", "8"],
    }


def test_every_example_has_a_tiny_run(tmp_path):
    assert sorted(arguments(tmp_path)) == sorted(p.name for p in EXAMPLES.glob("*.py"))


@pytest.mark.parametrize("name", sorted(arguments(Path("."))))
def test_example_runs(name, tmp_path, monkeypatch, capsys):
    if name in OPTIONAL:
        pytest.importorskip(OPTIONAL[name], reason=f"{name} needs the optional {OPTIONAL[name]} extra")
    monkeypatch.setattr(sys, "argv", [name, *arguments(tmp_path)[name]])
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    assert capsys.readouterr().out.strip()  # each prints its result
