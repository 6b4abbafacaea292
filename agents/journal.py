"""Finished episodes kept as they end, so an interrupted run loses none and ``--resume`` skips them.

A journal is an append-only JSON-lines file. Its first line describes the run
(``{"journal": 1, "run": {...}}``: the command, the configuration, the policy); a resumed run
must describe itself the same way. Every further line is one finished episode,
``{"key": [...], "arrays": {name: {"dtype": ..., "shape": [...], "data": base64}}}``: its arrays'
bytes, so a resumed run computes from exactly the numbers of the episodes it skips. Each line is
flushed to disk as it is written; a last line cut short by the interruption is dropped on resume.
"""

from __future__ import annotations

import base64
import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import fields
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from tqdm import tqdm

from coop_auv_env import dataset
from coop_auv_env.config import EnvConfig

VERSION = 1
FILENAME = "episodes.jsonl"  #: a journal's name in a command's output folder

Arrays = dict[str, np.ndarray]
Key = tuple[Any, ...]


def encode(arrays: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    out = {}
    for name, value in arrays.items():
        array = np.asarray(value, order="C")
        if array.dtype.hasobject:
            raise ValueError(f"{name}: an object array cannot be journaled")
        data = base64.b64encode(array.tobytes()).decode("ascii")
        out[name] = {"dtype": array.dtype.str, "shape": list(array.shape), "data": data}
    return out


def decode(encoded: Mapping[str, Mapping[str, Any]]) -> Arrays:
    return {
        name: np.frombuffer(base64.b64decode(e["data"]), np.dtype(e["dtype"])).reshape(e["shape"]).copy()
        for name, e in encoded.items()
    }


def plain(value: Any) -> Any:
    """``value`` as JSON reads it back (tuples as lists), to compare run descriptions."""
    return json.loads(json.dumps(value))


class Journal:
    """The finished episodes of one run, by key, and (with a ``path``) their file.

    Parameters:
        path: the JSON-lines file (``None``: keep the episodes in memory only).
        run: what the run is (JSON-able); a journal of another run is refused.
        resume: continue the journal at ``path`` if there is one; without it an existing journal
            is refused rather than overwritten.
    """

    def __init__(self, path: Path | None, run: Mapping[str, Any], resume: bool = False) -> None:
        self.path, self.run = path, plain(run)
        self.done: dict[Key, Arrays] = {}
        self.file = None
        if path is None:
            return
        if path.exists() and not resume:
            raise ValueError(f"{path}: exists, with the episodes of an earlier run; --resume continues it")
        if path.exists():
            self.read(path)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"journal": VERSION, "run": self.run}) + "\n")
        self.file = open(path, "a")  # closed by close() or the context manager

    def read(self, path: Path) -> None:
        """Load the episodes of ``path``, dropping (and truncating away) a last line cut short."""
        text = path.read_text()
        lines = text.splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            with open(path, "r+") as f:
                f.truncate(len(text.encode()) - len(lines.pop().encode()))
        try:
            head = json.loads(lines[0]) if lines else {}
        except json.JSONDecodeError:
            head = {}
        if head.get("journal") != VERSION:
            raise ValueError(f"{path}: not an episodes journal of this version ({VERSION})")
        if head["run"] != self.run:
            changed = sorted(k for k in self.run.keys() | head["run"].keys() if head["run"].get(k) != self.run.get(k))
            raise ValueError(f"{path}: written by another run (its {', '.join(changed)} differ); use another output")
        for number, line in enumerate(lines[1:], start=2):
            try:
                record = json.loads(line)
                self.done[tuple(record["key"])] = decode(record["arrays"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
                raise ValueError(f"{path}: line {number} is not an episode record ({error})") from None

    def __contains__(self, key: Key) -> bool:
        return key in self.done

    def write(self, key: Key, arrays: Mapping[str, np.ndarray]) -> None:
        """Keep one finished episode (on disk before returning, with a path)."""
        encoded = encode(arrays)
        if self.file is not None:
            self.file.write(json.dumps({"key": list(key), "arrays": encoded}) + "\n")
            self.file.flush()
            os.fsync(self.file.fileno())
        self.done[key] = decode(encoded)

    def keep(self, key: Key, compute: Callable[[], Mapping[str, np.ndarray]]) -> Arrays:
        """The episode ``key``'s arrays: the kept ones, or ``compute()``'s, written first."""
        if key not in self.done:
            self.write(key, compute())
        return self.done[key]

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None

    def __enter__(self) -> Journal:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()
        if kind is KeyboardInterrupt and self.path is not None:
            print(f"kept {len(self.done)} finished episodes in {self.path}; --resume continues", file=sys.stderr)


def run_description(command: str, config: EnvConfig, **more: Any) -> dict[str, Any]:
    """What a journal records of a run: the command, its configuration and ``more``."""
    return {"command": command, "config": json.loads(dataset.config_to_json(config)), **more}


def record(
    journal: Journal,
    config: EnvConfig,
    policy: dataset.MasterController,
    episodes: int,
    seed: int = 0,
    progress: str | None = None,
    key: Key = (),
) -> dataset.Dataset:
    """:func:`coop_auv_env.dataset.record`, one episode at a time, each kept in ``journal`` under
    ``(*key, seed)`` (and taken from it when there)."""
    seeds = range(seed, seed + episodes)
    runs = tqdm(seeds, desc=progress, unit="run", disable=progress is None)
    parts = [journal.keep((*key, s), lambda s=s: episode_arrays(config, policy, s)) for s in runs]
    arrays = {name: np.concatenate([p[name] for p in parts]) for name in parts[0] if name != "time"}
    return dataset.Dataset(config=config, time=parts[0]["time"], **arrays)


def episode_arrays(config: EnvConfig, policy: dataset.MasterController, seed: int) -> Arrays:
    """The arrays of the episode of ``seed``: a one-episode :class:`~coop_auv_env.dataset.Dataset`'s."""
    one = dataset.record(config, policy, 1, seed)
    return {f.name: getattr(one, f.name) for f in fields(one) if f.name != "config"}
