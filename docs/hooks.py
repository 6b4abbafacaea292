"""MkDocs hook: the manual's tables generated from the code's own definitions at build time.

A page asks for one with a marker on a line of its own, ``<!-- generated: NAME -->``:

- ``config``: every :func:`coop_auv_env.config.make_config` key, its realistic and paper default,
  the allowed values and the field's own comment (units, meaning), from the config dataclasses;
- ``env:SECTION``: a ``## SECTION`` of :class:`coop_auv_env.env.CoopAUVEnv`'s docstring (the
  manual of agents, actions, rewards, infos; its observation tables are the layouts'
  :meth:`coop_auv_env.observations.Layout.table`, tested);
- ``commands``: the ``coop-auv`` commands of :data:`agents.cli.COMMANDS`.

An unknown name fails the build, so a page cannot silently lose a table. The docstrings' reST
roles, which mkdocstrings leaves as text, become plain code spans.
"""

from __future__ import annotations

import inspect
import io
import re
import textwrap
import tokenize
from dataclasses import fields

MARKER = re.compile(r"^<!-- generated: (?P<name>[\w:. -]+) -->$", re.MULTILINE)
ROLE = re.compile(r":(?:func|class|mod|meth|data|attr):`~?([^`]+)`")
RENDERED_ROLE = re.compile(r":(?:func|class|mod|meth|data|attr):<code>~?")  #: a role mkdocstrings left in the HTML


def field_comments(cls: type) -> dict[str, str]:
    """Field name -> its trailing ``#:`` comment in ``cls``'s source."""
    comments, name = {}, None
    for token in tokenize.generate_tokens(io.StringIO(textwrap.dedent(inspect.getsource(cls))).readline):
        if token.type == tokenize.NAME and token.start[1] == 4 and name is None:
            name = token.string  # the first name on a class-body line
        elif token.type == tokenize.COMMENT and token.string.startswith("#:") and name:
            comments[name] = token.string[2:].strip()
        elif token.type == tokenize.NEWLINE:
            name = None
    return comments


def allowed(meta: dict) -> str:
    from coop_auv_env.config import interval

    if "choices" in meta:
        return " \\| ".join(f"`{c!r}`" for c in meta["choices"])
    if meta.get("boolean"):
        return "`True` \\| `False`"
    if meta.get("pair"):
        return "a pair of numbers" + (" or `None`" if meta.get("optional") else "")
    if "parse" in meta:
        return "see the description"
    return interval(meta)


def shown(value) -> str:
    """A default as code: floats to 6 significant digits (radians stay radians)."""
    if isinstance(value, float):
        return f"`{value:.6g}`"
    if isinstance(value, tuple) and all(isinstance(v, float) for v in value):
        return f"`({', '.join(f'{v:.6g}' for v in value)})`"
    return f"`{value!r}`"


def config_table() -> str:
    from coop_auv_env.config import OVERRIDE_KEYS, SECTIONS, EnvConfig, make_config

    realistic, paper = make_config("realistic"), make_config("paper")
    rows = ["| key | realistic | paper | allowed | meaning |", "|---|---|---|---|---|"]
    for key, (section, name) in OVERRIDE_KEYS.items():
        owner = EnvConfig if section is None else SECTIONS[section]
        meta = {f.name: f for f in fields(owner)}[name].metadata
        values = [getattr(c if section is None else getattr(c, section), name) for c in (realistic, paper)]
        rows.append(
            f"| `{key}` | {shown(values[0])} | {shown(values[1])} | {allowed(meta)} | "
            f"{field_comments(owner).get(name, '')} |"
        )
    return "\n".join(rows)


def env_section(title: str) -> str:
    """A ``## title`` section of the env's docstring, its reST roles as code spans."""
    from coop_auv_env.env import CoopAUVEnv

    doc = inspect.cleandoc(CoopAUVEnv.__doc__)
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", doc, re.MULTILINE | re.DOTALL)
    if match is None:
        raise ValueError(f"generated: the env docstring has no section {title!r}")
    return ROLE.sub(r"``\1``", match.group(1).strip())


def commands_table() -> str:
    from agents.cli import COMMANDS

    rows = ["| command | what it does |", "|---|---|"]
    return "\n".join(rows + [f"| `coop-auv {name}` | {text} |" for name, (_, text) in COMMANDS.items()])


def generated(name: str) -> str:
    if name == "config":
        return config_table()
    if name == "commands":
        return commands_table()
    kind, _, arg = name.partition(":")
    if kind == "env" and arg:
        return env_section(arg)
    raise ValueError(f"generated: unknown table {name!r}")


def on_page_markdown(markdown: str, **kwargs) -> str:
    return MARKER.sub(lambda m: generated(m.group("name")), markdown)


def on_page_content(html: str, **kwargs) -> str:
    """The docstrings' reST roles (``:func:`x```) as plain code spans in the API reference."""
    return RENDERED_ROLE.sub("<code>", html)
