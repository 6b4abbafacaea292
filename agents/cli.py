"""``coop-auv``: the project's command line (``coop-auv train ...``, ``coop-auv evaluate ...``).

A user error (a bad option or value, a missing or unloadable file) is one line on stderr naming
the argument and what is allowed, with exit status 2; ``--debug`` (anywhere on the line) shows
the traceback instead. Ctrl-C ends a command with status 130, after it has kept what it finished.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "train": ("agents.train", "train a master policy (SB3, or RLlib with --engine rllib)"),
    "evaluate": ("agents.evaluate", "Monte Carlo evaluation of master policies"),
    "analyze": ("agents.diagnostics", "redraw an evaluation's ping geometry and information figures"),
    "render": ("agents.render", "write one episode as a video (.gif, or .mp4)"),
    "record": ("agents.experiments.record", "record seeded episodes to a dataset file"),
    "reproduce-paper": ("agents.experiments.reproduce", "the paper's simulation against the Cramér-Rao bound"),
    "sweep": ("agents.experiments.sweep", "EKF and MHE over the bound across conditions"),
}
USAGE = f"usage: coop-auv [--debug] {{{','.join(COMMANDS)}}} [options]   (coop-auv COMMAND --help)"
INTERRUPTED = 130  #: exit status after Ctrl-C (128 + SIGINT)


def help_text() -> str:
    commands = "\n".join(f"  {name:<17}{text}" for name, (_, text) in COMMANDS.items())
    return f"{USAGE}\n\ncommands:\n{commands}\n\n--debug: show the traceback of an error\n"


def fail(message: str, status: int = 2) -> None:
    """Print ``message`` as one line on stderr and exit with ``status``."""
    print(" ".join(message.split()), file=sys.stderr)
    raise SystemExit(status)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    if argv[:1] in (["-h"], ["--help"]):
        print(help_text(), end="")
        return
    if not argv:
        fail(USAGE)
    if argv[0] not in COMMANDS:
        fail(f"coop-auv: error: unknown command {argv[0]!r}; allowed: {', '.join(COMMANDS)}")
    command, rest = argv[0], argv[1:]
    try:
        importlib.import_module(COMMANDS[command][0]).main(rest)
    except (ValueError, OSError) as error:  # bad input (UsageError among them) or files: named in the message
        if debug:
            raise
        fail(f"coop-auv {command}: error: {error}")
    except KeyboardInterrupt:
        if debug:
            raise
        fail(f"coop-auv {command}: interrupted", INTERRUPTED)


def run(command: str) -> None:
    """``coop-auv COMMAND`` with this process's arguments (``python -m agents.evaluate ...``)."""
    main([command, *sys.argv[1:]])


if __name__ == "__main__":
    main()
