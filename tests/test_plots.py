"""Names in figures (:func:`agents.experiments.plots.short_name`): a model by its run folder,
wherever the run lives, so a generated figure never shows a scratch path."""

import pytest

from agents.experiments.plots import short_name


@pytest.mark.parametrize(
    ("policy", "name"),
    [
        ("greedy", "greedy"),
        ("runs/ppo_s0/model.zip", "ppo_s0"),
        ("/tmp/tmpab12cd/ppo_s0/model.zip", "ppo_s0"),
        ("runs/ppo_1m/eval/best_model.zip", "ppo_1m/eval/best_model"),
        ("/tmp/tmpab12cd/residual_s2/eval/best_model.zip", "residual_s2/eval/best_model"),
        ("runs/old.zip", "old"),
        ("models/a/b.zip", "models/a/b"),
        ("/home/me/models/b.zip", "models/b"),
        ("model.zip", "model"),
    ],
)
def test_short_name(policy: str, name: str) -> None:
    assert short_name(policy) == name
