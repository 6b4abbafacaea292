"""The documentation: its code runs, its generated tables follow the code, its results are the generator's."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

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
        assert f'"results/{name}.md"' not in (DOCS / "results.md").read_text(), f"{name} is included but not kept"
        return
    page = make_results.render(name, make_results.EXPERIMENTS[name], json.loads(kept.read_text()))
    assert (DOCS / "results" / f"{name}.md").read_text() == page
    for figure, _ in make_results.EXPERIMENTS[name].figures:
        assert (DOCS / "results" / f"{name}_{figure}").stat().st_size > 0
