"""Throughput of the training input pipeline (datasets.streams), images per second.

Builds a Cambridge-format scene in a temporary folder (the real Shop Facade labels of tests/fixtures/,
334 frames, with generated 455x256 textured images, i.e. what the builder stores for a 1920x1080 frame,
and a ``reconstruction.nvm`` from ``dummy_data_generation.nvm_text``: one camera per frame, two outlier
points the builder drops with a warning), prepares it with the Cambridge builder, then times the training
stream: JPEG decode, random 224x224 crop, colour jitter, "inception" scaling, motor labels, batching,
with 2 grain workers. The first batches (worker start-up) are not timed.

    python -m benchmarks.input_pipeline [--workers 2] [--batch_size 64] [--batches 40] [--image_size 224]

``--quick``: a smoke run of the same code with :data:`QUICK`'s sizes (the first ``--frames_per_split``
label lines of each split, small batches; explicit flags still win); its figures are not benchmarks.

Last line: one JSON object with ``images_per_s``, ``batches_per_s``, ``workers``, ``batch_size``,
``image_size``, ``color_jitter``, ``timed_batches``, ``frames_prepared``, ``prepare_s``.
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import shutil
import tempfile
import time

import numpy as np
from PIL import Image
import tensorflow_datasets as tfds

import datasets  # noqa: F401  (registers the builders)
from configs import default
from datasets import streams
from datasets.cambridge_landmarks import cambridge_landmarks_dataset_builder as cambridge
from datasets.cambridge_landmarks import dummy_data_generation

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "cambridge_landmarks" / "ShopFacade"
LABEL_FILES = ("dataset_train.txt", "dataset_test.txt")
HEADER_LINES = 3  # of the official label files, before the "path X Y Z W P Q R" rows
STORED_SIZE = (455, 256)  # (width, height) the builder stores for 16:9 frames
COARSE_SIZE = (16, 9)  # (width, height) of the random colour field upsampled to STORED_SIZE
TEXTURE_SIGMA = 12.0  # grey levels of the per-pixel noise on top
# nvm focal of the generated frames, px: ~1670 px of the real 1920x1080 frames scaled to 455 px wide.
NVM_FOCAL_PX = 1670.0 * STORED_SIZE[0] / 1920
NVM_SEED = 0
# --quick (tests/benchmarks/test_quick.py): 8 + 8 frames, one 8-image batch of warm-up, 4 timed.
QUICK = {"frames_per_split": 8, "batch_size": 8, "batches": 4, "warmup": 1}


def textured_image(rng: np.random.Generator) -> Image.Image:
    """A 455x256 RGB image with photo-like statistics: smooth colour fields plus fine texture."""
    width, height = STORED_SIZE
    coarse = rng.uniform(0, 255, (COARSE_SIZE[1], COARSE_SIZE[0], 3)).astype(np.uint8)
    image = np.asarray(Image.fromarray(coarse).resize((width, height), Image.Resampling.BICUBIC), np.float32)
    image += rng.normal(0, TEXTURE_SIGMA, image.shape)
    return Image.fromarray(np.clip(image, 0, 255).astype(np.uint8))


def label_rows(name: str, frames_per_split: int | None) -> tuple[list[str], list[str]]:
    """(header lines, the first ``frames_per_split`` rows, all if None) of the fixture label file ``name``."""
    lines = (FIXTURES / name).read_text().splitlines()
    rows = [line for line in lines[HEADER_LINES:] if line.strip()]
    return lines[:HEADER_LINES], rows[:frames_per_split]


def write_scene(root: pathlib.Path, frames_per_split: int | None = None) -> int:
    """Writes ``root/ShopFacade``: label files, PNG images and ``reconstruction.nvm``; returns the frame count."""
    scene = root / "ShopFacade"
    scene.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    paths = []
    for name in LABEL_FILES:
        header, rows = label_rows(name, frames_per_split)
        (scene / name).write_text("".join(line + "\n" for line in header + rows))
        for row in rows:
            path = row.split()[0]
            (scene / path).parent.mkdir(parents=True, exist_ok=True)
            textured_image(rng).save(scene / path, format="PNG", compress_level=1)
            paths.append(path)
    nvm = dummy_data_generation.nvm_text(paths, seed=NVM_SEED, focal=NVM_FOCAL_PX)
    (scene / cambridge.RECONSTRUCTION).write_text(nvm)
    return len(paths)


def _parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch_size", type=int, default=64)
    parser.add_argument("--batches", type=int, default=40, help="timed batches")
    parser.add_argument("--warmup", type=int, default=3, help="untimed batches first")
    parser.add_argument("--image_size", type=int, default=224)
    parser.add_argument("--color_jitter", type=float, default=0.2)
    parser.add_argument("--frames_per_split", type=int, default=None,
                        help="first label rows of each split written (default: all 231 + 103)")
    parser.add_argument("--quick", action="store_true", help=f"smoke-run sizes {QUICK} (explicit flags win)")
    if parser.parse_known_args()[0].quick:
        parser.set_defaults(**QUICK)
    return parser.parse_args()


def main() -> None:
    """Builds the scene, times the stream, prints the JSON line."""
    args = _parse()
    logging.getLogger("absl").setLevel(logging.ERROR)

    root = pathlib.Path(tempfile.mkdtemp(prefix="input_pipeline_bench_"))
    try:
        frames = write_scene(root / "manual", args.frames_per_split)
        start = time.perf_counter()
        builder = tfds.builder("cambridge_landmarks/shop_facade", data_dir=root / "tfds")
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=root / "manual"))
        prepare_s = time.perf_counter() - start
        config = default.get_config()
        config.update(seed=0, dataset="cambridge_landmarks/shop_facade", data_dir=str(root / "tfds"),
                      manual_dir=str(root / "manual"), lam=10.0, image_size=args.image_size,
                      color_jitter=args.color_jitter, position_normalization="center", validation_fraction=0.0,
                      batch_size=args.batch_size, num_epochs=1000, num_workers=args.workers)
        dataset, _ = streams.make_train_dataset(config, process_index=0, process_count=1)
        iterator = iter(dataset)
        for _ in range(args.warmup):
            next(iterator)
        start = time.perf_counter()
        for _ in range(args.batches):
            batch = next(iterator)
        elapsed = time.perf_counter() - start
        iterator.close()
        assert batch["image"].shape == (args.batch_size, args.image_size, args.image_size, 3)
        result = {
            "images_per_s": round(args.batches * args.batch_size / elapsed, 1),
            "batches_per_s": round(args.batches / elapsed, 3),
            "workers": args.workers,
            "batch_size": args.batch_size,
            "image_size": args.image_size,
            "color_jitter": args.color_jitter,
            "timed_batches": args.batches,
            "frames_prepared": frames,
            "prepare_s": round(prepare_s, 1),
        }
        print(json.dumps(result))
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
