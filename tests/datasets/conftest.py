"""Shared fixtures: the real Shop Facade labels with small generated images, prepared once per session."""

from __future__ import annotations

import os
import pathlib
import sys

import ml_collections
import numpy as np
import pytest
import tensorflow_datasets as tfds

import datasets  # noqa: F401  (registers the builders)
from configs import default
from datasets import sources
from datasets.cambridge_landmarks import dummy_data_generation

# Helper modules of these tests (motor_oracle, ...) are imported by name.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "cambridge_landmarks" / "ShopFacade"
SHOP_FACADE_COUNTS = {"train": 231, "test": 103}
IMAGE_HEIGHT_WIDTH = (9, 16)


def image_paths(label_file: pathlib.Path) -> list[str]:
    """Image paths listed in a Cambridge label file (after its 3 header lines)."""
    lines = label_file.read_text().splitlines()[3:]
    return [line.split()[0] for line in lines if line.strip()]


def write_shop_facade(root: pathlib.Path, *, seed: int = 0) -> pathlib.Path:
    """Writes ``root/ShopFacade/``: the real label files, one tiny random PNG per labelled frame and a
    generated ``reconstruction.nvm`` with a camera for every labelled frame (the dummy data's
    ``nvm_text``: a non-unit quaternion, a far and a ``nan`` point).
    """
    scene = root / "ShopFacade"
    rng = np.random.default_rng(seed)
    for name in ("dataset_train.txt", "dataset_test.txt"):
        (scene / name).parent.mkdir(parents=True, exist_ok=True)
        (scene / name).write_bytes((FIXTURES / name).read_bytes())
        for path in image_paths(FIXTURES / name):
            image = rng.integers(0, 256, size=(*IMAGE_HEIGHT_WIDTH, 3), dtype=np.uint8)
            (scene / path).parent.mkdir(parents=True, exist_ok=True)
            (scene / path).write_bytes(sources.png_bytes(image))
    paths = [p for name in ("dataset_train.txt", "dataset_test.txt") for p in image_paths(FIXTURES / name)]
    (scene / "reconstruction.nvm").write_text(dummy_data_generation.nvm_text(paths, seed=seed))
    return scene


@pytest.fixture(scope="session")
def shop_facade_manual_dir(tmp_path_factory) -> pathlib.Path:
    """A manual dir holding the extracted ``ShopFacade/`` folder (real labels, generated images)."""
    root = tmp_path_factory.mktemp("manual")
    write_shop_facade(root)
    return root


@pytest.fixture(scope="session")
def shop_facade_data_dir(tmp_path_factory, shop_facade_manual_dir) -> pathlib.Path:
    """A TFDS data dir where ``cambridge_landmarks/shop_facade`` is prepared from the fixture."""
    data_dir = tmp_path_factory.mktemp("tfds")
    builder = tfds.builder("cambridge_landmarks/shop_facade", data_dir=data_dir)
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=shop_facade_manual_dir))
    return data_dir


@pytest.fixture()
def pipeline_config(shop_facade_data_dir, shop_facade_manual_dir) -> ml_collections.ConfigDict:
    """The default config on the prepared Shop Facade fixture: 64 px crops, batch 8, 2 epochs, no workers."""
    config = default.get_config()
    config.update(
        seed=7,
        dataset="cambridge_landmarks/shop_facade",
        data_dir=str(shop_facade_data_dir),
        manual_dir=str(shop_facade_manual_dir),
        lam=10.0,
        image_size=64,
        position_normalization="center_scale",
        batch_size=8,
        eval_batch_size=16,
        num_epochs=2,
        num_workers=0,
    )
    return config
