"""``coop-auv``'s command line: help, one-line user errors with exit status 2 (``--debug``: the
traceback), ``--set`` values, and policy specs parsed from their text and checked before any episode."""

import math
import subprocess
import sys

import pytest

from agents import episodes
from agents.cli import main
from agents.config_args import UsageError, parse_overrides
from agents.policies import Greedy
from agents.policy_spec import parse_spec, parse_specs


def test_help_exits_0_and_a_bare_command_line_2():
    helped = subprocess.run([sys.executable, "-m", "agents.cli", "--help"], capture_output=True, text=True)
    assert helped.returncode == 0 and "reproduce-paper" in helped.stdout and "--debug" in helped.stdout
    bare = subprocess.run([sys.executable, "-m", "agents.cli"], capture_output=True, text=True)
    assert bare.returncode == 2 and bare.stderr.startswith("usage: coop-auv")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fly"], "unknown command 'fly'; allowed: train, evaluate"),
        (["evaluate", "--set", "n_slavs=2"], "--set n_slavs: unknown configuration key; allowed keys: ['area'"),
        (["evaluate", "--set", "n_slaves=inf"], r"--set n_slaves: must be an integer in [1, 256], got inf"),
        (["evaluate", "--set", "n_slaves=nan"], r"--set n_slaves: must be an integer in [1, 256], got nan"),
        (["evaluate", "--set", "k={[1]:2}"], "--set k: '{[1]:2}' is not a value (unhashable type: 'list')"),
        (["evaluate", "--set", "max_range=-inf"], "--set max_range: must be a number in (0.0, inf], got -inf"),
        (["evaluate", "--set", "n_slaves"], "--set: expected KEY=VALUE, got 'n_slaves'"),
        (
            ["evaluate", "--policies", ""],
            "--policies: no policy given; give one or more of NAME[:KEY=VALUE...], scripted:NAME",
        ),
        (["evaluate", "--policies", "greedy,missing.zip"], "--policies: 'missing.zip': no SB3 model file"),
        (
            ["evaluate", "--policies", "teleport"],
            "--policies: 'teleport': unknown policy name 'teleport'; allowed names: abeam",
        ),
        (
            ["evaluate", "--policies", "scripted:teleport"],
            "--policies: 'scripted:teleport': unknown policy name 'teleport'",
        ),
        (["evaluate", "--policies", "circle:radius=inf"], "radius: must be a finite number > 0, got inf"),
        (
            ["evaluate", "--policies", "transit:speed=99"],
            "--policies: 'transit:speed=99': speed: must be in [0.5, 2.5] m/s",
        ),
        (
            ["evaluate", "--policies", "circle:radius=0"],
            "--policies: 'circle:radius=0': radius: must be a finite number > 0, got 0.0",
        ),
        (
            ["evaluate", "--policies", "circle:spin=1"],
            "'circle:spin=1': 'spin': unknown key (KEY one of radius, gain, speed)",
        ),
        (["evaluate", "--policies", "greedy:lookahead=two"], "'greedy:lookahead=two': lookahead: must be an int"),
        (["evaluate", "--policies", "greedy:parameters=yes"], "parameters: must be true or false, got 'yes'"),
        (["train", "--residual", "spiral"], "--residual: 'spiral': unknown policy name 'spiral'; allowed names: abeam"),
        (
            ["train", "--residual", "circle:radius=-5"],
            "--residual: 'circle:radius=-5': radius: must be a finite number > 0, got -5.0",
        ),
        (["train", "--residual", "circle:speed=9"], "--residual: 'circle:speed=9': speed: must be in [0.5, 2.5] m/s"),
        (["evaluate", "--policies", "ppo:x.zip"], "--policies: 'ppo:x.zip': unknown kind 'ppo'"),
        (["evaluate", "--policies", "greedy,scripted:greedy"], "the same policy as 'greedy'"),
        (
            ["evaluate", "--policies", "circle,circle:radius=300.0"],
            "'circle:radius=300.0': the same policy as 'circle'",
        ),
        (["evaluate", "--policies", "circle:gain=1:radius=200,circle:radius=200"], "the same policy as 'circle:gain"),
        (["evaluate", "--episodes", "0"], "--episodes: must be >= 1, got 0"),
        (["evaluate", "--episodes", "two"], "argument --episodes: invalid int value: 'two'"),
        (["evaluate", "--engine", "dask"], "argument --engine: invalid choice: 'dask'"),
        (["evaluate", "--resume"], "--resume: needs --out"),
        (["evaluate", "--slaves", "greedy"], "--slaves: 'greedy': allowed: mission or rllib:CHECKPOINT"),
        (
            ["evaluate", "--slaves", "rllib:missing"],
            "--slaves: 'rllib:missing': no RLlib checkpoint folder at 'missing'",
        ),
        (["evaluate", "--slaves", "rllib:x", "--engine", "batched"], "--slaves: --engine batched flies mission-"),
        (["record", "--out", "x.npz", "--policy", "sb3:"], "--policy: 'sb3:': no SB3 model file at ''"),
        (["reproduce-paper", "--master", "teleport"], "allowed names: abeam, circle, curved, greedy"),
        (["train", "--timesteps", "0"], "--timesteps: must be >= 1, got 0"),
        (["train", "--shaping", "nan"], "--shaping: must be a finite number >= 0, got nan"),
        (["train", "--algo", "recurrentppo", "--lstm-hidden", "0"], "--lstm-hidden: must be >= 1, got 0"),
        (["train", "--resume", "missing.zip"], "--resume: no checkpoint file at missing.zip"),
        (["train", "--algo", "dqn"], "argument --algo: invalid choice: 'dqn'"),
    ],
)
def test_a_user_error_is_one_line_naming_the_argument_with_status_2(argv, message, cli_error):
    line = cli_error(argv)
    assert line.startswith("coop-auv") and message in line


def test_debug_shows_the_error_itself():
    with pytest.raises(UsageError, match="--set n_slavs: unknown configuration key") as raised:
        main(["evaluate", "--debug", "--set", "n_slavs=2"])
    assert isinstance(raised.value.__cause__, ValueError)  # make_config's, kept in the traceback


def test_bad_policies_fail_before_any_episode(monkeypatch, cli_error, tmp_path):
    def no_episode(*args):
        raise AssertionError("an episode ran")

    monkeypatch.setattr(episodes, "run_episode", no_episode)
    line = cli_error(["evaluate", "--policies", "greedy,stationary,missing.zip", "--out", str(tmp_path / "eval")])
    assert "missing.zip" in line and not (tmp_path / "eval").exists()


def test_set_reads_inf_and_nan_as_floats_and_bare_words_as_strings():
    values = parse_overrides(["max_range=inf", "current=(0.0, -inf)", "gate=nan", "backend=casadi", "window = 8"])
    assert values["max_range"] == math.inf and values["current"] == (0.0, -math.inf) and math.isnan(values["gate"])
    assert values["backend"] == "casadi" and values["window"] == 8


def test_a_bare_name_is_scripted_even_beside_a_folder_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "greedy").mkdir()
    spec = parse_spec("greedy")
    assert (spec.kind, spec.target) == ("scripted", "greedy") and isinstance(spec.load(), Greedy)
    assert parse_spec("./greedy").kind == "rllib"  # a path: the folder, by its text


def test_explicit_and_bare_specs(tmp_path):
    model = tmp_path / "model.zip"
    model.write_bytes(b"")
    for text, kind, target in [
        (f"sb3:{model}", "sb3", str(model)),
        (f" {model} ", "sb3", str(model)),
        (f"rllib:{tmp_path}", "rllib", str(tmp_path)),
        (str(tmp_path), "rllib", str(tmp_path)),
        ("scripted:circle", "scripted", "circle"),
        ("circle:radius=200", "scripted", "circle:radius=200"),
        ("scripted:greedy:lookahead=6:criterion=trace", "scripted", "greedy:lookahead=6:criterion=trace"),
    ]:
        spec = parse_spec(text)
        assert (spec.kind, spec.target, spec.label) == (kind, target, text.strip())
    with pytest.raises(ValueError, match="no RLlib checkpoint folder"):
        parse_spec(f"rllib:{model}")
    with pytest.raises(ValueError, match=f"'{model}': the same policy as 'sb3:{model}'"):
        parse_specs([f"sb3:{model}", str(model)])
    # a scripted policy is its arguments: another radius is another policy, the default's the same
    assert [s.label for s in parse_specs(["circle", "circle:radius=200", "greedy"])] == [
        "circle",
        "circle:radius=200",
        "greedy",
    ]


def test_each_policy_is_loaded_once_per_run(monkeypatch):
    loads = []
    original = type(parse_spec("greedy")).load

    def counted(spec):
        loads.append(spec.label)
        return original(spec)

    monkeypatch.setattr(type(parse_spec("greedy")), "load", counted)
    main(["evaluate", "--policies", "stationary,transit", "--episodes", "3", "--set", "max_cycles=3"])
    assert loads == ["stationary", "transit"]
