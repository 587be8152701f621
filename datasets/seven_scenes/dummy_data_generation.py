"""Writes ``dummy_data/`` for the 7-Scenes builder tests, in the official layouts.

Run ``python -m datasets.seven_scenes.dummy_data_generation`` from the repository root; deterministic bytes.
Every scene has its official split files (``sequence12`` style lines, so Red Kitchen exercises two-digit
sequence numbers) and ``FRAMES_PER_SEQUENCE`` frames per sequence: tiny 8x6 colour PNGs, an 8x6 16-bit depth
PNG in millimetres (:func:`depth_map`: one pixel 0 and one 65535, both invalid), and
a pose file written like the originals (tab separated, 3-digit exponents such as ``9.9935108e-001``).

Layouts:
- ``chess.zip``, ``office.zip``, ``pumpkin.zip``, ``redkitchen.zip``, ``stairs.zip``: the official archive
  (``<scene>/TrainSplit.txt``, ``<scene>/TestSplit.txt``, nested ``<scene>/seq-XX.zip`` holding
  ``seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` and a ``seq-XX/Thumbs.db``);
- ``heads/``: the extracted scene folder with its nested sequence zips;
- ``fire/``: fully extracted (``fire/seq-XX/`` folders).
"""

from __future__ import annotations

import io
import zipfile

from etils import epath
import numpy as np
from PIL import Image

from datasets import sources
from datasets.cambridge_landmarks.dummy_data_generation import write_zip

DUMMY_DIR = epath.Path(__file__).parent / "dummy_data"
FRAMES_PER_SEQUENCE = 2
IMAGE_SIZE = (6, 8)  # (height, width): 4:3 like the real 640x480 frames

SPLITS = {
    "chess": ([1, 2, 4, 6], [3, 5]),
    "fire": ([1, 2], [3, 4]),
    "heads": ([2], [1]),
    "office": ([1, 3, 4, 5, 8, 10], [2, 6, 7, 9]),
    "pumpkin": ([2, 3, 6, 8], [1, 7]),
    "redkitchen": ([1, 2, 5, 7, 8, 11, 13], [3, 4, 6, 12, 14]),
    "stairs": ([2, 3, 5, 6], [1, 4]),
}
LAYOUTS = {"heads": "dir_of_zips", "fire": "extracted"}

EXPECTED_SPLITS = {
    scene: {"train": FRAMES_PER_SEQUENCE * len(train), "test": FRAMES_PER_SEQUENCE * len(test)}
    for scene, (train, test) in SPLITS.items()
}


def official_number(value: float) -> str:
    """``0.99935108 -> '9.9935108e-001'``: 8 significant digits, 3-digit exponent, like the pose files."""
    mantissa, exponent = f"{value:.7e}".split("e")
    return f"{mantissa}e{int(exponent):+04d}"


def pose_text(matrix: np.ndarray) -> str:
    """A 4x4 matrix in the pose-file format: rows of tab-separated numbers, each row ending in a tab."""
    return "".join("\t".join(official_number(v) for v in row) + "\t\n" for row in matrix)


def pose_matrix(sequence: int, frame: int) -> np.ndarray:
    """A camera-to-world 4x4 matrix distinct for every (sequence, frame): yaw about z, small tilt."""
    yaw = 0.3 * sequence + 0.1 * frame
    tilt = 0.05 * frame
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    matrix = np.eye(4)
    matrix[:3, :3] = rz @ rx
    matrix[:3, 3] = [0.1 * sequence, -0.2 * frame, 1.0 + 0.01 * sequence]
    return matrix


def depth_map(sequence: int, frame: int) -> np.ndarray:
    """uint16 ``IMAGE_SIZE`` depth in mm: ``1000 + 100 * row + 10 * column + sequence + frame``, pixel (0, 0)
    set to 0 and pixel (1, 1) to 65535 (the two invalid values)."""
    rows, cols = np.mgrid[0 : IMAGE_SIZE[0], 0 : IMAGE_SIZE[1]]
    depth = (1000 + 100 * rows + 10 * cols + sequence + frame).astype(np.uint16)
    depth[0, 0], depth[1, 1] = 0, 65535
    return depth


def depth_png_bytes(depth: np.ndarray) -> bytes:
    """16-bit grey PNG encoding of a uint16 ``(H, W)`` array (the 7-Scenes depth format)."""
    out = io.BytesIO()
    Image.fromarray(np.asarray(depth, np.uint16)).save(out, format="PNG")
    return out.getvalue()


def sequence_files(sequence: int, rng: np.random.Generator) -> dict[str, bytes]:
    """``{path inside seq-XX.zip: content}`` of one sequence, including a Thumbs.db."""
    name = f"seq-{sequence:02d}"
    files = {f"{name}/Thumbs.db": b"\xd0\xcf\x11\xe0 not an image"}
    for frame in range(FRAMES_PER_SEQUENCE):
        stem = f"{name}/frame-{frame:06d}"
        files[f"{stem}.color.png"] = sources.png_bytes(rng.integers(0, 256, (*IMAGE_SIZE, 3), dtype=np.uint8))
        files[f"{stem}.depth.png"] = depth_png_bytes(depth_map(sequence, frame))
        files[f"{stem}.pose.txt"] = pose_text(pose_matrix(sequence, frame)).encode()
    return files


def zip_bytes(files: dict[str, bytes]) -> bytes:
    """The bytes of a deterministic zip holding ``files`` (with directory entries, like the originals)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        folders = sorted({name.split("/")[0] + "/" for name in files})
        for folder in folders:
            archive.writestr(zipfile.ZipInfo(folder, (2013, 1, 1, 0, 0, 0)), b"")
        for name in sorted(files):
            archive.writestr(zipfile.ZipInfo(name, (2013, 1, 1, 0, 0, 0)), files[name])
    return buffer.getvalue()


def scene_files(scene: str, seed: int) -> dict[str, bytes]:
    """``{path relative to the scene folder: content}``; sequences as zips unless fully extracted."""
    rng = np.random.default_rng(seed)
    train, test = SPLITS[scene]
    files = {
        "TrainSplit.txt": "".join(f"sequence{n}\n" for n in train).encode(),
        "TestSplit.txt": "".join(f"sequence{n}\n" for n in test).encode(),
    }
    for number in sorted(train + test):
        content = sequence_files(number, rng)
        if LAYOUTS.get(scene) == "extracted":
            files.update(content)
        else:
            files[f"seq-{number:02d}.zip"] = zip_bytes(content)
    return files


def main() -> None:
    """Rewrites ``dummy_data/`` from scratch."""
    if DUMMY_DIR.exists():
        DUMMY_DIR.rmtree()
    DUMMY_DIR.mkdir()
    for seed, scene in enumerate(sorted(SPLITS)):
        files = scene_files(scene, seed)
        if scene in LAYOUTS:
            for name, data in files.items():
                (DUMMY_DIR / scene / name).parent.mkdir(parents=True, exist_ok=True)
                (DUMMY_DIR / scene / name).write_bytes(data)
        else:
            write_zip(DUMMY_DIR / f"{scene}.zip", {f"{scene}/{k}": v for k, v in files.items()}, with_dir_entries=True)


if __name__ == "__main__":
    main()
