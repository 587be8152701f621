"""SIFT features of a stored frame and matches between two frames' descriptors.

Map frames and queries go through the same :func:`grey` and :func:`extract` (COLMAP's CPU SIFT,
``pycolmap``, on the frame's grey levels as PIL converts them), so a query that is a map frame has
exactly its features.
Keypoints ``(N, 2)`` float64 are in COLMAP's pixel convention (the centre of the top-left pixel at
``(0.5, 0.5)``); descriptors ``(N, 128)`` uint8, COLMAP's (L1-root normalised, times 512, clipped).
"""

from __future__ import annotations

import functools

import numpy as np
from PIL import Image

from datasets import sources
from datasets.colmap_scene import colmap_model

DESCRIPTOR_SCALE = 512.0  # COLMAP stores a unit SIFT descriptor times 512 as uint8


def grey(image_bytes: bytes, where: str = "<image bytes>") -> np.ndarray:
    """uint8 ``(H, W)`` grey levels of an encoded image (a stored frame), decoded as
    ``datasets.sources.decode_image`` decodes it (upright RGB), then PIL's RGB -> L."""
    return grey_of(np.asarray(sources.decode_image(image_bytes, where=where)))


def grey_of(rgb: np.ndarray) -> np.ndarray:
    """uint8 ``(H, W)`` grey levels of an RGB uint8 ``(H, W, 3)`` image (PIL's RGB -> L)."""
    return np.ascontiguousarray(np.asarray(Image.fromarray(np.asarray(rgb, np.uint8)).convert("L"), np.uint8))


@functools.lru_cache(maxsize=4)
def _extractor(max_features: int, num_threads: int):
    pycolmap = colmap_model.import_pycolmap()
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = int(num_threads)
    options.sift.max_num_features = int(max_features)
    return pycolmap.FeatureExtractor.create(options, device=pycolmap.Device.cpu)


def extract(image: np.ndarray, max_features: int, num_threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(keypoints (N, 2) float64, descriptors (N, 128) uint8)`` of a grey image uint8 ``(H, W)``: at
    most ``max_features`` SIFT features (module docstring for the conventions)."""
    keypoints, descriptors = _extractor(int(max_features), int(num_threads)).extract_from_uint8_array(
        np.ascontiguousarray(image, np.uint8))
    xy = np.array([(k.x, k.y) for k in keypoints], np.float64).reshape(-1, 2)
    return xy, np.asarray(descriptors.data, np.uint8).reshape(-1, 128)


def match(descriptors_a: np.ndarray, descriptors_b: np.ndarray, ratio: float) -> np.ndarray:
    """Int ``(M, 2)`` index pairs ``(i, j)`` of descriptors ``(A, 128)`` and ``(B, 128)`` (uint8, as
    :func:`extract`) that are each other's nearest neighbour and pass Lowe's ratio test (nearest distance
    below ``ratio`` times the second nearest, in ``b`` for ``a``'s descriptor)."""
    if len(descriptors_a) == 0 or len(descriptors_b) < 2:
        return np.zeros((0, 2), np.int64)
    a = np.asarray(descriptors_a, np.float32) / DESCRIPTOR_SCALE
    b = np.asarray(descriptors_b, np.float32) / DESCRIPTOR_SCALE
    sq = np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2.0 * (a @ b.T), 0.0)
    best = np.argmin(sq, axis=1)
    two = np.partition(sq, 1, axis=1)[:, :2]
    passes = np.sqrt(two[:, 0]) < ratio * np.sqrt(two[:, 1])
    mutual = np.argmin(sq, axis=0)[best] == np.arange(len(a))
    rows = np.flatnonzero(passes & mutual)
    return np.stack([rows, best[rows]], axis=1).astype(np.int64)
