"""Master policies named on the command line: ``scripted:NAME`` (or ``NAME:KEY=VALUE...``, a
scripted policy with parameters: :func:`agents.policies.scripted_factory`), ``sb3:PATH`` and ``rllib:PATH``,
parsed and checked before any episode runs, and each loaded once; and the slaves' policy
(``--slaves``): ``mission`` or the slave module of an RLlib checkpoint (:func:`parse_slaves`).

A spec without a kind is read from its text alone, never from the file system: one ending in
``.zip`` is an SB3 model, another with a ``/`` an RLlib checkpoint folder, anything else a
scripted name (a folder named ``greedy/`` leaves ``greedy`` the scripted planner).

SB3 zips and RLlib checkpoints are pickles: loading one runs the code it holds. Load only files
you trust.
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from agents.policies import SCRIPTED, Factory, MasterPolicy, scripted_factory
from coop_auv_env.config import EnvConfig

KINDS = ("scripted", "sb3", "rllib")
FORMS = "NAME[:KEY=VALUE...], scripted:NAME, sb3:PATH.zip or rllib:PATH"
MISSION = "mission"  #: the ``--slaves`` of slaves on their missions (the zero action)
SLAVE_FORMS = f"{MISSION} or rllib:CHECKPOINT"


@dataclass(frozen=True)
class PolicySpec:
    """A checked policy spec: its ``kind`` (one of :data:`KINDS`), ``target`` (the scripted name or
    the path), ``label`` (the text given: the policy's name in results) and the ``role`` it flies
    (an RLlib checkpoint's ``"master"`` or ``"slave"`` module)."""

    kind: str
    target: str
    label: str
    factory: Factory | None = field(default=None, compare=False)  #: builds a scripted policy
    role: str = "master"

    def load(self) -> MasterPolicy:
        """A new policy; a file that cannot be loaded raises ``ValueError`` naming it."""
        if self.factory is not None:
            return self.factory()
        try:
            if self.kind == "sb3":
                from agents.sb3_policy import SB3Policy

                return SB3Policy(self.target)
            from agents.rllib_policy import RLlibPolicy  # Ray only for RLlib checkpoints

            return RLlibPolicy(self.target, self.role)
        except ValueError:
            raise
        except Exception as error:  # a corrupt or foreign file fails in whatever unpickling it runs
            raise ValueError(f"{self.label}: cannot load {self.target} ({type(error).__name__}: {error})") from error

    def resolved(self) -> PolicySpec:
        """The spec with its path made absolute (for workers elsewhere); a scripted one as it is."""
        return self if self.factory is not None else replace(self, target=str(Path(self.target).resolve()))


def bare_kind(text: str) -> str:
    if text.endswith(".zip"):
        return "sb3"
    return "rllib" if "/" in text or os.sep in text else "scripted"


def parse_spec(text: str, scripted: Mapping[str, Callable[..., MasterPolicy]] = SCRIPTED) -> PolicySpec:
    """The :class:`PolicySpec` of ``text`` (``scripted`` gives the allowed names); ``ValueError``
    naming it and what is allowed if the name is unknown or the file missing."""
    label = text.strip()
    kind, sep, target = label.partition(":")
    if not sep or "/" in kind or os.sep in kind:
        kind, target = bare_kind(label), label
    elif kind in scripted:  # NAME:KEY=VALUE...
        kind, target = "scripted", label
    elif kind not in KINDS:
        raise ValueError(f"{label!r}: unknown kind {kind!r}; allowed: {FORMS}")
    target = target.strip()
    if kind == "scripted":
        factory = scripted_factory(target, scripted, label, others=" (or sb3:PATH.zip, rllib:PATH)")
        return PolicySpec(kind, target, label, factory)
    if kind == "sb3" and not Path(target).is_file():
        raise ValueError(f"{label!r}: no SB3 model file at {target!r}")
    if kind == "rllib" and not Path(target).is_dir():
        raise ValueError(f"{label!r}: no RLlib checkpoint folder at {target!r}")
    return PolicySpec(kind, target, label)


def parse_specs(
    texts: Sequence[str], scripted: Mapping[str, Callable[..., MasterPolicy]] = SCRIPTED
) -> list[PolicySpec]:
    """The specs of ``texts`` (empty entries skipped): at least one, each policy once."""
    specs = [parse_spec(t, scripted) for t in texts if t.strip()]
    if not specs:
        raise ValueError(f"no policy given; give one or more of {FORMS}, comma-separated")
    seen: dict[tuple, str] = {}
    for spec in specs:
        key = identity(spec)
        if key in seen:
            raise ValueError(f"{spec.label!r}: the same policy as {seen[key]!r}; give each once")
        seen[key] = spec.label
    return specs


def identity(spec: PolicySpec) -> tuple:
    """What makes two specs one policy: a scripted one's constructor and all its arguments, the
    defaults filled in (``circle`` is ``circle:radius=300``); a file's kind and path."""
    if not isinstance(spec.factory, functools.partial):
        return (spec.kind, spec.target)
    arguments = inspect.signature(spec.factory.func).bind(**spec.factory.keywords)
    arguments.apply_defaults()
    return (spec.kind, spec.factory.func, tuple(sorted(arguments.arguments.items())))


def parse_slaves(text: str) -> PolicySpec | None:
    """``--slaves``: ``None`` for :data:`MISSION` (every slave on its mission), else the spec of the
    ``slave`` module of the RLlib checkpoint ``rllib:CHECKPOINT``; ``ValueError`` otherwise."""
    label = text.strip()
    if label == MISSION:
        return None
    if not label.startswith("rllib:"):
        raise ValueError(f"{label!r}: allowed: {SLAVE_FORMS}")
    return replace(parse_spec(label), role="slave")


def load_policy(spec: PolicySpec, config: EnvConfig) -> MasterPolicy:
    """``spec``'s policy, loaded and reset on ``config`` (a model trained for another observation
    fails here, before any episode)."""
    policy = spec.load()
    try:
        policy.reset(config)
    except ValueError as error:
        if spec.factory is None:  # a model's own error names its file
            raise
        raise ValueError(f"{spec.label!r}: {error}") from error  # a parameter out of the configuration's range
    return policy


def load_policies(specs: Sequence[PolicySpec], config: EnvConfig) -> dict[str, MasterPolicy]:
    """:func:`load_policy` of each spec, by label: each policy loaded once."""
    return {spec.label: load_policy(spec, config) for spec in specs}
