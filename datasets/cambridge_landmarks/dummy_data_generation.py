r"""Writes ``dummy_data/`` for the Cambridge Landmarks builder tests, in the official layouts.

Run ``python -m datasets.cambridge_landmarks.dummy_data_generation`` from the repository root; the output is
byte-for-byte deterministic. Images are tiny 16x9 PNGs (the builder upsamples them to 455x256).

What each scene exercises (the builder tests assert the resulting counts):

- ``KingsCollege.zip``: the official zip layout (``KingsCollege/`` at the top, README, reconstruction.nvm,
  a ``Thumbs.db``), the real line ``seq7/frame00039.png -13.182436 ...`` quoted in the release.
- ``OldHospital.zip``: zip layout with directory entries; 3 train / 2 test.
- ``ShopFacade/``: an extracted folder.
- ``StMarysChurch/``: extracted, quaternions of norm 1.045 (renormalised and counted).
- ``GreatCourt/``: extracted, one training pose at ~3e9 m and one with ``nan`` (both dropped, counted).
- ``Street.zip``: training images in ``img_east/ img_north/ img_south/ img_west/``, test in ``img/``; one
  test quaternion of norm ~2.01 with ``w < 0``; CRLF line endings.

Every scene has a ``reconstruction.nvm`` (:func:`nvm_text`, with a non-unit quaternion and two outlier
points); Shop Facade's has no camera for ``seq4/frame00100.png`` (a frame stored without points).
"""

from __future__ import annotations

import zipfile

from etils import epath
import numpy as np

from datasets import sources

DUMMY_DIR = epath.Path(__file__).parent / "dummy_data"
HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
IMAGE_SIZE = (9, 16)  # (height, width), 16:9 like the real 1920x1080 frames
_DATE = (2015, 6, 1, 0, 0, 0)
NVM_FOCAL = 14.0  # px of the 16x9 dummy frames (~1670 px for the real 1920x1080 ones)
POINTS_PER_CAMERA = 3
NVM_MISSING = {"ShopFacade": ("seq4/frame00100.png",)}

# scene -> (layout, {split: [label lines]})
SCENES: dict[str, tuple[str, dict[str, list[str]]]] = {
    "KingsCollege": (
        "zip",
        {
            "train": [
                "seq1/frame00001.png -1.000000 2.000000 1.700000 0.678307 0.569025 -0.308146 0.348075",
                "seq1/frame00002.png -1.500000 2.500000 1.710000 0.700000 0.550000 -0.300000 0.340000",
                "seq7/frame00039.png -13.182436 -18.442966 1.724784 0.678307 0.569025 -0.308146 0.348075",
            ],
            "test": [
                "seq2/frame00010.png 10.000000 -5.000000 1.800000 0.600000 0.600000 -0.350000 0.390000",
                "seq2/frame00011.png 10.500000 -5.200000 1.810000 0.610000 0.600000 -0.340000 0.380000",
            ],
        },
    ),
    "OldHospital": (
        "zip",
        {
            "train": [
                "seq1/frame00001.png 3.000000 4.000000 1.600000 0.5 0.5 -0.5 0.5",
                "seq1/frame00003.png 3.200000 4.100000 1.600000 0.52 0.49 -0.5 0.49",
                "seq3/frame00001.png -3.000000 8.000000 1.650000 0.4 0.6 -0.4 0.565685",
            ],
            "test": [
                "seq2/frame00001.png 0.000000 0.000000 1.500000 1.0 0.0 0.0 0.0",
                "seq2/frame00002.png 0.100000 0.000000 1.500000 0.0 1.0 0.0 0.0",
            ],
        },
    ),
    "ShopFacade": (
        "dir",
        {
            "train": [
                "seq2/frame00001.png -11.664603 -8.199192 1.947634 0.639489 0.635026 -0.309130 0.303701",
                "seq2/frame00002.png -11.571129 -8.124575 1.927274 0.639631 0.633421 -0.311817 0.304007",
                "seq4/frame00100.png 2.000000 -9.000000 1.900000 0.71 0.68 -0.12 0.11",
            ],
            "test": [
                "seq1/frame00001.png -0.157816 -10.413150 1.832074 0.712261 0.682691 -0.123193 0.106962",
                "seq1/frame00002.png -0.179848 -10.468066 1.825172 0.710979 0.683292 -0.124735 0.109825",
            ],
        },
    ),
    "StMarysChurch": (
        "dir",
        {
            "train": [
                "seq1/frame00001.png 1.0 1.0 1.0 0.7389 0.7389 0.0 0.0",
                "seq1/frame00002.png 1.1 1.0 1.0 1.045 0.0 0.0 0.0",
                "seq2/frame00001.png 5.0 -3.0 1.2 0.5 0.5 0.5 0.5",
            ],
            "test": [
                "seq4/frame00001.png 2.0 2.0 1.0 0.0 0.0 1.045 0.0",
                "seq4/frame00002.png 2.1 2.0 1.0 0.6 0.8 0.0 0.0",
            ],
        },
    ),
    "GreatCourt": (
        "dir",
        {
            "train": [
                "seq1/frame00001.png 10.0 20.0 1.8 0.5 0.5 -0.5 0.5",
                "seq1/frame00002.png 2987654321.0 -1234567890.0 15.0 0.5 0.5 -0.5 0.5",
                "seq1/frame00003.png 10.5 20.5 1.8 0.5 0.5 -0.5 0.5",
                "seq2/frame00001.png nan 21.0 1.8 0.5 0.5 -0.5 0.5",
                "seq2/frame00002.png -30.0 40.0 2.0 0.5 0.5 -0.5 0.5",
            ],
            "test": [
                "seq3/frame00001.png 0.0 30.0 1.7 0.5 0.5 -0.5 0.5",
                "seq3/frame00002.png 1.0 31.0 1.7 0.5 0.5 -0.5 0.5",
            ],
        },
    ),
    "Street": (
        "zip",
        {
            "train": [
                "img_east/frame00001.png 100.0 5.0 2.0 0.5 0.5 -0.5 0.5",
                "img_north/frame00001.png 100.0 6.0 2.0 0.5 0.5 -0.5 0.5",
                "img_south/frame00001.png 100.0 7.0 2.0 0.5 0.5 -0.5 0.5",
                "img_west/frame00001.png 100.0 8.0 2.0 0.5 0.5 -0.5 0.5",
            ],
            "test": [
                "img/frame00001.png -200.0 3.0 2.0 -1.005 1.005 -1.005 1.005",
                "img/frame00002.png -201.0 3.0 2.0 0.5 0.5 -0.5 0.5",
            ],
        },
    ),
}

EXPECTED_SPLITS = {
    "kings_college": {"train": 3, "test": 2},
    "old_hospital": {"train": 3, "test": 2},
    "shop_facade": {"train": 3, "test": 2},
    "st_marys_church": {"train": 3, "test": 2},
    "great_court": {"train": 3, "test": 2},
    "street": {"train": 4, "test": 2},
}


def nvm_text(image_paths: list[str], *, seed: int, focal: float = NVM_FOCAL) -> str:
    """A VisualSFM ``NVM_V3`` file for ``image_paths``, deterministic in ``seed``: one camera per image,
    named ``.jpg`` as in the release, the first with a quaternion of norm 2; ``POINTS_PER_CAMERA`` points
    per camera, each seen by its camera and the next; plus a point 2e4 m away and one with ``nan`` (both
    dropped by the builder, and counted).

    Camera ``i`` sits at ``(i, 0, 1.5)`` with the identity world-to-camera quaternion (camera 0 writes it
    as ``2 0 0 0``); point ``j`` (``POINTS_PER_CAMERA`` per camera, coordinates from ``seed``) is observed
    by cameras ``j // POINTS_PER_CAMERA`` and the next one (modulo the count). Then the two outliers, both
    observed by camera 0.
    """
    rng = np.random.default_rng(1000 + seed)
    count = len(image_paths)
    lines = ["NVM_V3", "", str(count)]
    for i, path in enumerate(image_paths):
        q = "2 0 0 0" if i == 0 else "1 0 0 0"
        lines.append(f"{path[:-4]}.jpg {focal:g} {q} {i:g} 0 1.5 0.01 0")
    points = []
    for j in range(POINTS_PER_CAMERA * count):
        xyz = np.round(rng.uniform(-5, 5, 3), 6)
        owner = j // POINTS_PER_CAMERA
        seen = sorted({owner, (owner + 1) % count})
        observations = " ".join(f"{c} {j} {1.5 * c:g} {-0.5 * c:g}" for c in seen)
        points.append(f"{xyz[0]:.6f} {xyz[1]:.6f} {xyz[2]:.6f} {10 + j % 200} 20 30 {len(seen)} {observations}")
    points.append("20000.0 0.0 1.0 255 0 0 1 0 0 1.0 1.0")
    points.append("nan 1.0 1.0 0 255 0 1 0 1 2.0 2.0")
    lines += ["", str(len(points)), *points, "", "0", ""]
    return "\n".join(lines)


def scene_files(scene: str, lines: dict[str, list[str]], *, seed: int, newline: str = "\n") -> dict[str, bytes]:
    """``{relative path: content}`` of one scene folder: label files, README, images, a Thumbs.db."""
    rng = np.random.default_rng(seed)
    files = {"README.md": f"Dummy {scene} scene for tests (not real data).\n".encode()}
    for split, rows in lines.items():
        text = HEADER + "".join(row + "\n" for row in rows)
        files[f"dataset_{split}.txt"] = text.replace("\n", newline).encode()
        for row in rows:
            image = rng.integers(0, 256, size=(*IMAGE_SIZE, 3), dtype=np.uint8)
            files[row.split()[0]] = sources.png_bytes(image)
    labelled = [row.split()[0] for rows in lines.values() for row in rows]
    in_model = [path for path in labelled if path not in NVM_MISSING.get(scene, ())]
    files["reconstruction.nvm"] = nvm_text(in_model, seed=seed).encode()
    first_folder = sorted({path.split("/")[0] for path in files if "/" in path})[0]
    files[f"{first_folder}/Thumbs.db"] = b"\xd0\xcf\x11\xe0 not an image"
    return files


def write_zip(path: epath.Path, files: dict[str, bytes], *, with_dir_entries: bool) -> None:
    """Writes ``files`` into a zip with fixed timestamps (deterministic bytes)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        written = set()
        for name in sorted(files):
            if with_dir_entries:
                parts = name.split("/")[:-1]
                for end in range(1, len(parts) + 1):
                    folder = "/".join(parts[:end]) + "/"
                    if folder not in written:
                        archive.writestr(zipfile.ZipInfo(folder, _DATE), b"")
                        written.add(folder)
            archive.writestr(zipfile.ZipInfo(name, _DATE), files[name], compress_type=zipfile.ZIP_DEFLATED)


def main() -> None:
    """Rewrites ``dummy_data/`` from scratch."""
    if DUMMY_DIR.exists():
        DUMMY_DIR.rmtree()
    DUMMY_DIR.mkdir()
    for seed, (scene, (layout, lines)) in enumerate(sorted(SCENES.items())):
        files = scene_files(scene, lines, seed=seed, newline="\r\n" if scene == "Street" else "\n")
        if layout == "zip":
            prefixed = {f"{scene}/{name}": data for name, data in files.items()}
            write_zip(DUMMY_DIR / f"{scene}.zip", prefixed, with_dir_entries=scene != "KingsCollege")
        else:
            for name, data in files.items():
                (DUMMY_DIR / scene / name).parent.mkdir(parents=True, exist_ok=True)
                (DUMMY_DIR / scene / name).write_bytes(data)


if __name__ == "__main__":
    main()
