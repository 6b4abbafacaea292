"""The random numbers of one decision step, drawn from each env's own generator.

Every env of a batch has its own ``np.random.Generator``; a step takes one block of standard
normals and one block of uniforms from each, in a fixed layout. The same seed therefore gives the
same episode whether the env runs alone or as row ``e`` of a vectorized batch.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


def draw_per_env(rngs: list[np.random.Generator], draw) -> np.ndarray:
    """``(E, ...)``: ``draw(rng)`` for each env's generator, stacked."""
    return np.stack([draw(rng) for rng in rngs])


@dataclass(frozen=True)
class StepNoise:
    """One step's noise for ``E`` envs, ``K`` sub-steps, ``S`` slaves, ``M`` masters.

    Attributes:
        speed, heading: ``(E, K, S)`` standard normals for the DVL and the compass.
        slave_depth: ``(E, S)``, master_depth: ``(E, M)`` standard normals for the depth sensors.
        range: ``(E, S, 2M)`` standard normals for the range noise of each candidate ping.
        burst: ``(E, 2, S)`` uniforms: whether and when an interference burst starts.
        channel: ``(E, 4, S, 2M)`` uniforms: loss, multipath, its size, a false detection.
    """

    speed: np.ndarray
    heading: np.ndarray
    slave_depth: np.ndarray
    master_depth: np.ndarray
    range: np.ndarray
    burst: np.ndarray
    channel: np.ndarray

    @classmethod
    def draw(cls, rngs: list[np.random.Generator], substeps: int, n_slaves: int, n_masters: int) -> StepNoise:
        normal, uniform = _layout(substeps, n_slaves, n_masters)
        normals, uniforms = np.empty((len(rngs), normal.size)), np.empty((len(rngs), uniform.size))
        for rng, normal_row, uniform_row in zip(rngs, normals, uniforms):  # written in place: no stacking
            rng.standard_normal(out=normal_row)
            rng.random(out=uniform_row)
        return cls(**normal.split(normals), **uniform.split(uniforms))


@dataclass(frozen=True)
class Block:
    """Named fields laid end to end in one ``(E, size)`` block of random numbers."""

    fields: tuple[tuple[str, tuple[int, ...], int, int], ...]  #: name, shape, start, stop
    size: int

    @classmethod
    def of(cls, shapes: dict[str, tuple[int, ...]]) -> Block:
        fields, start = [], 0
        for name, shape in shapes.items():
            fields.append((name, shape, start, start + math.prod(shape)))
            start += math.prod(shape)
        return cls(tuple(fields), start)

    def split(self, block: np.ndarray) -> dict[str, np.ndarray]:
        """``(E, size)`` -> named ``(E, *shape)`` views."""
        return {name: block[:, a:b].reshape(len(block), *shape) for name, shape, a, b in self.fields}


@functools.cache
def _layout(k: int, s: int, m: int) -> tuple[Block, Block]:
    """The normal and uniform blocks of a step with ``k`` sub-steps, ``s`` slaves, ``m`` masters."""
    normal = {"speed": (k, s), "heading": (k, s), "slave_depth": (s,), "master_depth": (m,), "range": (s, 2 * m)}
    return Block.of(normal), Block.of({"burst": (2, s), "channel": (4, s, 2 * m)})
