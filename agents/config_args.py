"""Command-line pieces the subcommands share: the user-error type, the argument parser, and the
environment configuration (``--preset`` and repeated ``--set key=value``)."""

from __future__ import annotations

import argparse
import ast
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, NoReturn

from coop_auv_env.config import EnvConfig, make_config

NAMED_FLOATS = {"inf": math.inf, "nan": math.nan}  #: names ``--set`` reads as floats, e.g. max_range=inf


class UsageError(ValueError):
    """A bad command-line argument; ``coop-auv`` shows its message as one line and exits with status 2."""


class CommandParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors raise :class:`UsageError` (one line) instead of printing the usage."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


@contextmanager
def blame(argument: str) -> Iterator[None]:
    """Re-raise a ``ValueError`` of the block as a :class:`UsageError` naming ``argument``."""
    try:
        yield
    except UsageError:
        raise
    except ValueError as error:
        raise UsageError(f"{argument}: {error}") from error


def add_quiet_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bar (there is none when stderr is no terminal)"
    )


def shows_progress(args: argparse.Namespace) -> bool:
    """Whether a command shows its progress bar: not ``--quiet``, and stderr is a terminal."""
    return not args.quiet and sys.stderr.isatty()


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="realistic", choices=["realistic", "paper"])
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a make_config override, e.g. --set n_slaves=4 --set max_range=inf (repeatable)",
    )


class NamedFloats(ast.NodeTransformer):
    """Replaces the names ``inf`` and ``nan`` by their float constants."""

    def visit_Name(self, node: ast.Name) -> ast.AST:
        return ast.Constant(NAMED_FLOATS[node.id]) if node.id in NAMED_FLOATS else node


def literal(text: str) -> Any:
    """A Python literal, where ``inf`` and ``nan`` name floats (``-inf``, ``(0, inf)``); ``ValueError``
    or ``SyntaxError`` if ``text`` is none."""
    return ast.literal_eval(NamedFloats().visit(ast.parse(text.strip(), mode="eval")))


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["n_slaves=4", "backend=casadi", "max_range=inf"]`` -> ``{"n_slaves": 4, "backend": "casadi",
    "max_range": inf}``; a :class:`UsageError` naming ``--set`` and the key otherwise."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = literal(text)
        except (ValueError, SyntaxError):
            out[key] = text  # a bare word: a string choice such as backend=casadi
        except (TypeError, MemoryError, RecursionError) as error:  # e.g. {[1]: 2}: an unhashable key
            raise UsageError(f"--set {key}: {text!r} is not a value ({error})") from None
    return out


def checked_config(preset: str, overrides: dict[str, Any]) -> EnvConfig:
    """:func:`make_config` with its errors as :class:`UsageError` of ``--set`` (they name the key)."""
    try:
        return make_config(preset, **overrides)
    except ValueError as error:
        raise UsageError(f"--set {error}") from error


def config_from_args(args: argparse.Namespace) -> tuple[EnvConfig, dict[str, Any]]:
    overrides = parse_overrides(args.overrides)
    return checked_config(args.preset, overrides), overrides
