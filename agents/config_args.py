"""Environment configuration on the command line: ``--preset`` and repeated ``--set key=value``."""

from __future__ import annotations

import argparse
import ast
from typing import Any

from coop_auv_env.config import EnvConfig, make_config


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="realistic", choices=["realistic", "paper"])
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a make_config override, e.g. --set n_slaves=4 --set max_range=1500.0 (repeatable)",
    )


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["n_slaves=4", "backend='casadi'"]`` -> ``{"n_slaves": 4, "backend": "casadi"}``."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[key.strip()] = text  # a bare word: a string choice such as backend=casadi
    return out


def config_from_args(args: argparse.Namespace) -> tuple[EnvConfig, dict[str, Any]]:
    overrides = parse_overrides(args.overrides)
    return make_config(args.preset, **overrides), overrides
