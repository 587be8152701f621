"""Which image pairs COLMAP matches: by walk order, all of them, or by what the images look like.

Names are the model's image names; a sequence is a folder, its images in natural order. Retrieval
(:func:`retrieval_pairs`) is a bag of visual words of the images' own SIFT descriptors (a vocabulary of
``VOCABULARY_WORDS`` words k-means-fitted to a sample of them, TF-IDF weights, cosine similarity): it
pairs images of different walks over the same place, which walk order cannot, with no vocabulary file to
download.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
from scipy.cluster.vq import kmeans2, vq

from datasets.colmap_scene import colmap_model

VOCABULARY_WORDS = 256  # visual words of the retrieval's vocabulary
VOCABULARY_SAMPLE = 50_000  # descriptors it is fitted to
VOCABULARY_SEED = 0


def sequential_pairs(names: list[str], overlap: int, quadratic: bool = True) -> list[tuple[str, str]]:
    """Each image with the ``overlap`` images after it in ``names`` (and, ``quadratic``, with those
    ``2^k`` after it for ``2^k > overlap``: loop closure along the walk), within one sequence (folder)."""
    pairs = []
    by_folder: dict[str, list[str]] = {}
    for name in names:
        by_folder.setdefault(os.path.dirname(name), []).append(name)
    for members in by_folder.values():
        for i in range(len(members)):
            steps = set(range(1, overlap + 1))
            if quadratic:
                steps |= {2 ** k for k in range(int(overlap).bit_length(), len(members).bit_length() + 1)}
            pairs += [(members[i], members[i + s]) for s in sorted(steps) if i + s < len(members)]
    return pairs


def exhaustive_pairs(names: list[str]) -> list[tuple[str, str]]:
    """Every pair of ``names``."""
    return list(itertools.combinations(names, 2))


def cross_pairs(group: list[str], names: list[str]) -> list[tuple[str, str]]:
    """Every image of ``group`` with every other image of ``names`` (each unordered pair once)."""
    seen, out = set(), []
    for a in group:
        for b in names:
            key = tuple(sorted((a, b)))
            if a != b and key not in seen:
                seen.add(key)
                out.append((a, b))
    return out


def window_pairs(group: list[str], names: list[str], window: int) -> list[tuple[str, str]]:
    """Each image of ``group`` with the images within ``window`` places of it in ``names`` (walk order),
    in its own folder."""
    index = {n: i for i, n in enumerate(names)}
    pairs = set()
    for a in group:
        i = index[a]
        for b in names[max(0, i - window):i + window + 1]:
            if b != a and os.path.dirname(b) == os.path.dirname(a):
                pairs.add(tuple(sorted((a, b))))
    return sorted(pairs)


def bag_of_words(descriptors: dict[str, np.ndarray], words: int = VOCABULARY_WORDS,
                 sample: int = VOCABULARY_SAMPLE, seed: int = VOCABULARY_SEED) -> dict[str, np.ndarray]:
    """Each image's TF-IDF bag of visual words, L2-normalised ``(words,)``, from its SIFT descriptors
    ``(n, 128)`` (any dtype); the vocabulary is k-means on ``sample`` descriptors drawn from all images."""
    stacked = np.concatenate([d for d in descriptors.values() if len(d)]).astype(np.float32)
    rng = np.random.default_rng(seed)
    chosen = stacked[rng.choice(len(stacked), size=min(sample, len(stacked)), replace=False)]
    words = min(words, len(chosen))
    centres, _ = kmeans2(chosen, words, iter=10, minit="++", seed=seed)
    counts = {}
    for name, d in descriptors.items():
        labels = vq(d.astype(np.float32), centres)[0] if len(d) else np.zeros(0, int)
        counts[name] = np.bincount(labels, minlength=words).astype(np.float64)
    document_frequency = np.sum([c > 0 for c in counts.values()], axis=0)
    idf = np.log(len(counts) / np.maximum(document_frequency, 1))
    out = {}
    for name, c in counts.items():
        v = (c / max(c.sum(), 1.0)) * idf
        out[name] = v / (np.linalg.norm(v) or 1.0)
    return out


def retrieval_pairs(vectors: dict[str, np.ndarray], group: list[str], k: int) -> list[tuple[str, str]]:
    """Each image of ``group`` with its ``k`` most similar other images (cosine of :func:`bag_of_words`)."""
    names = list(vectors)
    matrix = np.stack([vectors[n] for n in names])
    pairs = set()
    for a in group:
        order = [names[j] for j in np.argsort(-(matrix @ vectors[a]), kind="stable") if names[j] != a]
        pairs |= {tuple(sorted((a, b))) for b in order[:k]}
    return sorted(pairs)


def database_descriptors(database: str) -> dict[str, np.ndarray]:
    """``{image name: (n, 128) uint8}`` SIFT descriptors of the images in a COLMAP database."""
    pycolmap = colmap_model.import_pycolmap()
    with pycolmap.Database.open(database) as db:
        return {im.name: np.asarray(db.read_descriptors(im.image_id).data) for im in db.read_all_images()}
