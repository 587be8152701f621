"""Paired comparisons of two methods over seeds and test frames: a hierarchical bootstrap and Holm's step.

Errors are arrays ``(S, N)``: seed ``s`` of method a and seed ``s`` of method b are paired (the same seed
of the study), and frame ``n`` is the same test frame for both. The statistic is the difference of the
seed-averaged median errors, ``mean_s median_n a[s] - mean_s median_n b[s]``. The bootstrap resamples
seeds with replacement, then frames with replacement within each drawn seed (the same frames for a and
b, which keeps the pairing), and recomputes the statistic; the 95 % interval is its 2.5 and 97.5
percentiles, the two-sided p-value ``min(1, 2 min(P*(d <= 0), P*(d >= 0)))`` with the add-one rule.
"""

from __future__ import annotations

import numpy as np


def median_difference(a: np.ndarray, b: np.ndarray) -> float:
    """``mean_s median(a[s]) - mean_s median(b[s])`` for errors ``(S, N)`` (or ``(N,)``: one seed)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    return float(np.mean(np.median(a, axis=-1)) - np.mean(np.median(b, axis=-1)))


def _check(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    if a.shape != b.shape or a.ndim != 2 or a.size == 0:
        raise ValueError(f"paired errors: expected two (seeds, frames) arrays of one shape, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("paired errors: non-finite values (a method's non-finite predictions must be counted "
                         "as failures before comparing)")
    return a, b


def bootstrap_differences(a, b, samples: int, seed: int = 0, chunk: int = 1000) -> np.ndarray:
    """``(samples,)`` bootstrap replicates of :func:`median_difference` (seeds, then frames within each
    drawn seed, resampled with replacement; ``a``, ``b`` errors ``(S, N)``, paired by seed and frame)."""
    a, b = _check(a, b)
    seeds, frames = a.shape
    rng = np.random.default_rng(seed)
    out = []
    for start in range(0, samples, chunk):
        n = min(chunk, samples - start)
        s = rng.integers(0, seeds, size=(n, seeds))  # drawn seeds
        f = rng.integers(0, frames, size=(n, seeds, frames))  # frames within each drawn seed
        rows = s[:, :, None]
        ma = np.median(a[rows, f], axis=-1).mean(axis=-1)
        mb = np.median(b[rows, f], axis=-1).mean(axis=-1)
        out.append(ma - mb)
    return np.concatenate(out)


def paired_bootstrap(a, b, samples: int = 10_000, seed: int = 0) -> dict:
    """The comparison of a against b: ``{"difference", "ci95": [lo, hi], "p_value", "samples"}``.

    ``difference`` is :func:`median_difference` on the data; the interval and the two-sided p-value come
    from :func:`bootstrap_differences` (see the module docstring).
    """
    a, b = _check(a, b)
    replicates = bootstrap_differences(a, b, samples, seed)
    lo, hi = np.percentile(replicates, [2.5, 97.5])
    below = (np.sum(replicates <= 0) + 1) / (samples + 1)
    above = (np.sum(replicates >= 0) + 1) / (samples + 1)
    return {"difference": median_difference(a, b), "ci95": [float(lo), float(hi)],
            "p_value": float(min(1.0, 2.0 * min(below, above))), "samples": int(samples)}


def holm(p_values, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Holm's step-down correction of a family of p-values ``(m,)``.

    Returns ``(adjusted (m,), significant (m,) bool)`` in the input order: sorted ascending, the i-th
    (0-based) adjusted value is ``max_{j <= i} min(1, (m - j) p_(j))``; significant where adjusted < alpha.
    """
    p = np.asarray(p_values, np.float64)
    if p.ndim != 1 or np.any((p < 0) | (p > 1)) or np.any(~np.isfinite(p)):
        raise ValueError(f"holm: expected p-values in [0, 1], got {p_values!r}")
    m = len(p)
    order = np.argsort(p, kind="stable")
    stepped = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted_sorted = np.maximum.accumulate(stepped) if m else stepped
    adjusted = np.empty(m)
    adjusted[order] = adjusted_sorted
    return adjusted, adjusted < alpha
