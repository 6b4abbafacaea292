"""``coop-auv``: the project's command line (``coop-auv train ...``, ``coop-auv evaluate ...``)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    commands = ("train", "evaluate")
    if not argv or argv[0] not in commands:
        print(f"usage: coop-auv {{{','.join(commands)}}} [options]   (coop-auv COMMAND --help)")
        raise SystemExit(2)
    if argv[0] == "train":
        from agents.train import main as command
    else:
        from agents.evaluate import main as command
    command(argv[1:])


if __name__ == "__main__":
    main()
