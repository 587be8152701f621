"""Shared helpers for the posenet tests: configs, a tiny backbone, random batches."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cga
from configs import default

LAM = 10.0


def make_config(loss="motor_mse", head="paper", width=0.125, lr=1e-3, num_classes=16, **optimizer):
    """``configs.default.get_config()`` with a tiny network and the given loss, head and optimiser fields
    (``optimizer``: any ``config.optimizer`` field, e.g. ``grad_clip_norm=1.0``). Locked: setting a field
    that the default config lacks raises instead of adding it."""
    c = default.get_config()
    c.lock()
    c.lam = LAM
    c.loss = loss
    c.beta = 10.0
    c.model.update(width=width, head=head, num_classes=num_classes)
    c.optimizer.update({"learning_rate": lr, "decay_steps": 1000, **optimizer})
    return c


class TinyBackbone(nn.Module):
    """A one-convolution stand-in for Inception v3: ``(B, H, W, 3) -> (B, features)``."""

    features: int = 16

    @nn.compact
    def __call__(self, x, train: bool):
        x = nn.Conv(self.features, (3, 3), strides=(2, 2), use_bias=False)(x)
        x = nn.BatchNorm(use_running_average=not train, use_scale=False, momentum=0.9)(x)
        return jnp.mean(nn.relu(x), axis=(1, 2))


FOCAL = 60.0  # pixels, random_batch's pinhole focal length
NUM_POINTS, NUM_PADDING = 16, 2  # random_batch's points per frame; the last NUM_PADDING are padding


def random_batch(batch=4, size=75, seed=0, lam=LAM):
    """A batch in the pipeline's format with random poses (positions ~ N(0, 1)) and images, and per frame
    ``NUM_POINTS`` points: the first ones seen by the camera at depth 2-6 inside its ``size`` x ``size``
    image (``intrinsics`` ``FOCAL, FOCAL, size/2, size/2``), the last ``NUM_PADDING`` padding holding NaN."""
    rng = np.random.default_rng(seed)
    position = rng.normal(size=(batch, 3)).astype(np.float32)
    q = rng.normal(size=(batch, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    image = rng.uniform(-1, 1, (batch, size, size, 3)).astype(np.float32)
    depth = rng.uniform(2.0, 6.0, (batch, NUM_POINTS, 1))
    pixels = rng.uniform(0.0, size, (batch, NUM_POINTS, 2)) - size / 2
    camera = np.concatenate([pixels * depth / FOCAL, depth], axis=-1)
    rotation = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    points = np.einsum("bij,bkj->bki", rotation, camera) + position[:, None, :]
    points[:, NUM_POINTS - NUM_PADDING :] = np.nan
    valid = np.ones((batch, NUM_POINTS), np.float32)
    valid[:, NUM_POINTS - NUM_PADDING :] = 0.0
    return {
        "image": image,
        "motor": np.asarray(cga.motor_from_pose(position, q, lam).coeffs, np.float32),
        "target_position": position,
        "position": position,
        "orientation": q,
        "points": points.astype(np.float32),
        "points_valid": valid,
        "intrinsics": np.tile(np.array([FOCAL, FOCAL, size / 2, size / 2], np.float32), (batch, 1)),
    }


@pytest.fixture(name="make_config")
def _make_config_fixture():
    """:func:`make_config`: the default config with a tiny network and the given overrides."""
    return make_config


@pytest.fixture(name="random_batch")
def _random_batch_fixture():
    """:func:`random_batch`: a random batch in the pipeline's format."""
    return random_batch


@pytest.fixture(name="tiny_backbone")
def _tiny_backbone_fixture():
    """:class:`TinyBackbone`."""
    return TinyBackbone


@pytest.fixture
def fast_compile():
    """Compile with most XLA optimisations off (these tests are compile-bound, not run-bound)."""
    old = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", old)
