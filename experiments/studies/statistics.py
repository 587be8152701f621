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
from scipy import stats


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


# --- frames in walks: the block bootstrap (the loss study's third pass, 2026-12-23) ---------------------
#
# Test frames are consecutive frames of a few walks, so neighbouring frames' errors are correlated and a
# frame-by-frame resampling understates the spread. The block bootstrap below resamples seeds, then, within
# each drawn seed and each walk, contiguous blocks of ``block`` frames (the moving-block bootstrap of
# Kunsch 1989: block starts drawn uniformly from the walk's ``n - block + 1`` starts, blocks concatenated
# and cut to the walk's length; a walk shorter than ``block`` is one block). The same frames are drawn for
# a and b, which keeps the pairing. ``block = 1`` is :func:`bootstrap_differences` with the frames drawn
# within each walk (a stratified bootstrap).


def walk_blocks(walks, block: int) -> list[np.ndarray]:
    """The frame indices of each walk, in order: ``walks`` ``(N,)`` labels (frames of one walk need not be
    adjacent in the array, their order within it is kept); ``block`` >= 1 frames per block."""
    if int(block) < 1:
        raise ValueError(f"block bootstrap: the block length must be at least 1, got {block}")
    walks = np.asarray(walks)
    return [np.flatnonzero(walks == w) for w in dict.fromkeys(walks.tolist())]


def block_resample(rng: np.random.Generator, groups: list[np.ndarray], block: int, shape: tuple) -> np.ndarray:
    """``(*shape, N)`` frame indices: for each leading index, every walk of ``groups`` (:func:`walk_blocks`)
    rebuilt from blocks of ``block`` consecutive frames of it, drawn with replacement."""
    parts = []
    for frames in groups:
        n = len(frames)
        length = min(int(block), n)
        count = -(-n // length)  # blocks per walk, the last one cut
        starts = rng.integers(0, n - length + 1, size=(*shape, count))
        positions = (starts[..., None] + np.arange(length)).reshape(*shape, count * length)[..., :n]
        parts.append(frames[positions])
    return np.concatenate(parts, axis=-1)


def block_bootstrap_differences(a, b, walks, block: int, samples: int, seed: int = 0,
                                chunk: int = 500) -> np.ndarray:
    """``(samples,)`` replicates of :func:`median_difference`: seeds resampled with replacement, then, within
    each drawn seed, each walk's frames in blocks of ``block`` (:func:`block_resample`). ``a``, ``b``:
    errors ``(S, N)`` paired by seed and frame; ``walks``: ``(N,)`` each frame's walk."""
    a, b = _check(a, b)
    groups = walk_blocks(walks, block)
    if sum(len(g) for g in groups) != a.shape[1]:
        raise ValueError(f"block bootstrap: {len(np.asarray(walks))} walk labels for {a.shape[1]} frames")
    seeds = a.shape[0]
    rng = np.random.default_rng(seed)
    out = []
    for start in range(0, samples, chunk):
        n = min(chunk, samples - start)
        s = rng.integers(0, seeds, size=(n, seeds))[:, :, None]
        f = block_resample(rng, groups, block, (n, seeds))
        out.append(np.median(a[s, f], axis=-1).mean(axis=-1) - np.median(b[s, f], axis=-1).mean(axis=-1))
    return np.concatenate(out)


def bootstrap_interval(difference: float, replicates: np.ndarray) -> dict:
    """``{"difference", "ci95", "p_value", "samples"}`` of a paired ``difference`` and its bootstrap
    ``replicates`` ``(samples,)``: percentile 95 % interval and the two-sided p-value ``2 min(P(r <= 0),
    P(r >= 0))`` with the +1 correction, capped at 1."""
    samples = len(replicates)
    lo, hi = np.percentile(replicates, [2.5, 97.5])
    below = (np.sum(replicates <= 0) + 1) / (samples + 1)
    above = (np.sum(replicates >= 0) + 1) / (samples + 1)
    return {"difference": float(difference), "ci95": [float(lo), float(hi)],
            "p_value": float(min(1.0, 2.0 * min(below, above))), "samples": int(samples)}


def paired_block_bootstrap(a, b, walks, block: int, samples: int = 10_000, seed: int = 0) -> dict:
    """As :func:`paired_bootstrap` (``{"difference", "ci95", "p_value", "samples"}``, the same p-value rule),
    with the frames resampled in blocks within their walks (:func:`block_bootstrap_differences`), plus
    ``"block"``."""
    a, b = _check(a, b)
    replicates = block_bootstrap_differences(a, b, walks, block, samples, seed)
    return {**bootstrap_interval(median_difference(a, b), replicates), "block": int(block)}


def seed_level_t_test(a, b) -> dict:
    """The paired t-test over seeds of the per-seed median differences ``d_s = median(a[s]) - median(b[s])``
    (errors ``(S, N)``): ``{"mean", "t", "p_value", "seeds"}``, two-sided, ``S - 1`` degrees of freedom.
    All ``d_s`` equal: p 1 when they are 0, else 0 (no spread, a sure sign); one seed: p None."""
    a, b = _check(a, b)
    d = np.median(a, axis=-1) - np.median(b, axis=-1)
    mean = float(np.mean(d))
    if len(d) < 2:
        return {"mean": mean, "t": None, "p_value": None, "seeds": int(len(d))}
    sd = float(np.std(d, ddof=1))
    if sd == 0.0:
        return {"mean": mean, "t": None, "p_value": 1.0 if mean == 0.0 else 0.0, "seeds": int(len(d))}
    t = mean / (sd / np.sqrt(len(d)))
    return {"mean": mean, "t": float(t), "p_value": float(2.0 * stats.t.sf(abs(t), df=len(d) - 1)),
            "seeds": int(len(d))}


# --- the block length, from the autocorrelation of validation errors ------------------------------------


def autocorrelation(x, max_lag: int) -> np.ndarray:
    """``(max_lag + 1,)`` sample autocorrelation ``r_k = sum_t (x_t - m)(x_{t+k} - m) / sum_t (x_t - m)^2``
    of a series ``(n,)`` (``r_0 = 1``; a constant series gives zeros past lag 0)."""
    x = np.asarray(x, np.float64) - np.mean(x)
    denominator = float(np.dot(x, x))
    out = np.zeros(max_lag + 1)
    out[0] = 1.0
    if denominator == 0.0:
        return out
    for k in range(1, min(max_lag, len(x) - 1) + 1):
        out[k] = float(np.dot(x[:-k], x[k:])) / denominator
    return out


def _flat_top(t: np.ndarray) -> np.ndarray:
    t = np.abs(t)
    return np.where(t <= 0.5, 1.0, np.where(t <= 1.0, 2.0 * (1.0 - t), 0.0))


def politis_white_block(x) -> dict:
    """The automatic block length of Politis and White (2004, corrected by Patton, Politis and White 2009)
    for the circular/moving block bootstrap of one series ``(n,)``.

    The autocorrelation is taken as negligible past the smallest lag ``m`` after which ``K_N = max(5,
    ceil(sqrt(log10 n)))`` consecutive values lie within ``2 sqrt(log10 n / n)``; with ``M = 2m`` and the
    flat-top window ``lam``, ``G = sum_{|k|<=M} lam(k/M) |k| R(k)``, ``g = sum lam(k/M) R(k)`` (``R`` the
    autocovariance), ``b = (2 G^2 / ((4/3) g^2))^(1/3) n^(1/3)``, kept within ``[1, min(3 sqrt(n), n/3)]``.

    Returns ``{"block": b (float), "lag": m, "n": n}``.
    """
    x = np.asarray(x, np.float64)
    n = len(x)
    if n < 8:
        raise ValueError(f"politis_white_block: {n} values are too few to estimate a block length")
    k_n = max(5, int(np.ceil(np.sqrt(np.log10(n)))))
    m_max = int(np.ceil(np.sqrt(n))) + k_n
    bound = 2.0 * np.sqrt(np.log10(n) / n)
    rho = autocorrelation(x, min(n - 1, m_max + k_n))
    m = m_max
    for lag in range(0, m_max + 1):
        window = np.abs(rho[lag + 1:lag + 1 + k_n])
        if len(window) == k_n and np.all(window < bound):
            m = lag
            break
    big_m = min(2 * max(m, 1), m_max)
    centred = x - x.mean()
    lags = np.arange(-big_m, big_m + 1)
    cov = np.array([np.dot(centred[:n - abs(k)], centred[abs(k):]) / n for k in lags])
    weights = _flat_top(lags / big_m)
    g = float(np.sum(weights * cov))
    big_g = float(np.sum(weights * np.abs(lags) * cov))
    cap = min(3.0 * np.sqrt(n), n / 3.0)
    if g <= 0.0:
        return {"block": 1.0, "lag": int(m), "n": int(n)}
    block = (2.0 * big_g ** 2 / ((4.0 / 3.0) * g ** 2)) ** (1.0 / 3.0) * n ** (1.0 / 3.0)
    return {"block": float(np.clip(block, 1.0, cap)), "lag": int(m), "n": int(n)}


def block_length(series) -> dict:
    """The loss study's block length: the largest :func:`politis_white_block` over ``series`` (each a walk's
    per-frame validation errors of one model and metric, in frame order), rounded up (the conservative
    choice: a longer block widens the interval). Returns ``{"block": int, "estimates": [float, ...]}``."""
    estimates = [politis_white_block(s)["block"] for s in series]
    if not estimates:
        raise ValueError("block_length: no validation series")
    return {"block": int(np.ceil(max(estimates))), "estimates": [float(e) for e in estimates]}
