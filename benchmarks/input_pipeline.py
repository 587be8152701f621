"""Throughput of the training input pipeline (datasets.streams), images per second.

Builds a Cambridge-format scene in a temporary folder (the real Shop Facade labels of
tests/fixtures/, 334 frames, with generated 455x256 textured images, i.e. what the builder stores for a
1920x1080 frame), prepares it with the Cambridge builder, then times the training stream: JPEG decode,
random 224x224 crop, colour jitter, "inception" scaling, motor labels, batching, with 2 grain workers.
The first batches (worker start-up) are not timed.

    python -m benchmarks.input_pipeline [--workers 2] [--batch_size 64] [--batches 40] [--image_size 224]

Last line: one JSON object with ``images_per_s``.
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

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "cambridge_landmarks" / "ShopFacade"
STORED_SIZE = (455, 256)  # (width, height) the builder stores for 16:9 frames


def textured_image(rng: np.random.Generator) -> Image.Image:
    """A 455x256 image with photo-like statistics: smooth colour fields plus fine texture."""
    width, height = STORED_SIZE
    coarse = rng.uniform(0, 255, (9, 16, 3)).astype(np.uint8)
    image = np.asarray(Image.fromarray(coarse).resize((width, height), Image.Resampling.BICUBIC), np.float32)
    image += rng.normal(0, 12, image.shape)
    return Image.fromarray(np.clip(image, 0, 255).astype(np.uint8))


def write_scene(root: pathlib.Path) -> int:
    """Writes ``root/ShopFacade`` (labels + PNG images); returns the number of frames."""
    scene = root / "ShopFacade"
    rng = np.random.default_rng(0)
    count = 0
    for name in ("dataset_train.txt", "dataset_test.txt"):
        scene.mkdir(parents=True, exist_ok=True)
        text = (FIXTURES / name).read_text()
        (scene / name).write_text(text)
        for line in text.splitlines()[3:]:
            if line.strip():
                path = scene / line.split()[0]
                path.parent.mkdir(parents=True, exist_ok=True)
                textured_image(rng).save(path, format="PNG", compress_level=1)
                count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch_size", type=int, default=64)
    parser.add_argument("--batches", type=int, default=40, help="timed batches")
    parser.add_argument("--warmup", type=int, default=3, help="untimed batches first")
    parser.add_argument("--image_size", type=int, default=224)
    parser.add_argument("--color_jitter", type=float, default=0.2)
    args = parser.parse_args()
    logging.getLogger("absl").setLevel(logging.ERROR)

    root = pathlib.Path(tempfile.mkdtemp(prefix="input_pipeline_bench_"))
    try:
        frames = write_scene(root / "manual")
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
