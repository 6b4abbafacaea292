"""Hypothesis strategies and settings shared by the property-based tests (``test_properties_*``)."""

from __future__ import annotations

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp


def fast(examples: int = 40) -> settings:
    """Reproducible in CI: the same ``examples`` every run, no example database, no deadline (shared cores)."""
    return settings(derandomize=True, database=None, deadline=None, max_examples=examples)


#: physical magnitudes (m, m^2, s): large enough to matter, far from float overflow
MAGNITUDE = 1e6
finite = st.floats(-MAGNITUDE, MAGNITUDE, allow_nan=False, allow_infinity=False)
anything = st.one_of(finite, st.sampled_from([np.nan, np.inf, -np.inf]))


def arrays(shape: tuple[int, ...], elements: st.SearchStrategy = finite) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, shape, elements=elements)


def positive_definite(batch: int) -> st.SearchStrategy[np.ndarray]:
    """``(batch, 2, 2)`` covariances ``A A^T + I / 10`` m^2, of standard deviations up to ~100 m."""
    return arrays((batch, 2, 2), st.floats(-100, 100)).map(lambda a: a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2))


#: junk no estimator or env should take for numbers: strings, containers, ragged lists, complex
junk = st.sampled_from(["a", "1.0", b"xy", None, {}, {"x": 1.0}, [[1.0, 2.0], [3.0]], [1.0, "a"], 1 + 2j, 10**400])


def maybe_broken(good: st.SearchStrategy, shapes: list[tuple[int, ...]]) -> st.SearchStrategy:
    """Mostly ``good``; else an array of another of ``shapes`` (with NaN/inf), or junk."""
    others = st.sampled_from(shapes).flatmap(lambda shape: arrays(shape, anything))
    return st.one_of(good, good, others, junk)


def is_symmetric_psd(cov: np.ndarray, definite: bool = False) -> bool:
    """Every ``(2, 2)`` of ``cov`` symmetric and positive (semi)definite, by ``numpy.linalg.eigvalsh``."""
    scale = np.maximum(np.abs(cov).max(axis=(-1, -2)), 1.0)
    symmetric = np.abs(cov - np.swapaxes(cov, -1, -2)).max(axis=(-1, -2)) <= 1e-9 * scale
    smallest = np.linalg.eigvalsh(cov)[..., 0] if cov.size else np.zeros(cov.shape[:-2])
    return bool(np.all(symmetric) and np.all(smallest > 0 if definite else smallest >= -1e-9 * scale))
