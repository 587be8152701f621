"""Contact sheet of a synthetic scene: 16 frames spread over the training walks, in a 4 x 4 grid.

Usage::

    python -m datasets.synthetic_scene.contact_sheet --config=courtyard --out=docs/synthetic_courtyard.png

Frames are rendered with the builder's own config and renderer (the pixels the dataset stores, before
JPEG), each labelled with its sequence, frame number and camera position (world, metres).
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
from PIL import Image, ImageDraw

from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb

CONFIGS = {c.name: c for c in ssb.Builder.BUILDER_CONFIGS}


def sheet(config: ssb.SyntheticSceneConfig, split: str = "train", count: int = 16, columns: int = 4) -> Image.Image:
    """A (rows * H, columns * W) RGB image of ``count`` frames evenly spaced over ``split``'s walks."""
    seqs = ssb.make_sequences(config)[split]
    refs = [(s, f) for s in seqs for f in range(len(s.positions))]
    pick = [refs[i] for i in np.linspace(0, len(refs) - 1, count).round().astype(int)]
    positions = np.stack([s.positions[f] for s, f in pick])
    rotations = np.stack([s.rotations[f] for s, f in pick])
    images = list(ssb.render_frames(config, positions, rotations))
    h, w = images[0].shape[:2]
    rows = -(-count // columns)
    out = Image.new("RGB", (columns * w, rows * h), (0, 0, 0))
    draw = ImageDraw.Draw(out)
    for i, (img, (s, f), p) in enumerate(zip(images, pick, positions)):
        x, y = (i % columns) * w, (i // columns) * h
        out.paste(Image.fromarray(img), (x, y))
        label = f"{s.name}/{f:05d}  ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.2f}) m"
        draw.rectangle((x, y, x + 6 * len(label) + 6, y + 13), fill=(0, 0, 0))
        draw.text((x + 3, y + 1), label, fill=(255, 255, 255))
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", choices=sorted(CONFIGS), default="courtyard")
    parser.add_argument("--split", choices=("train", "test"), default="train")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet(CONFIGS[args.config], args.split).save(args.out, optimize=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
