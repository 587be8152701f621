"""Every Python block of the README and of docs/own_scene.md runs as written, in a folder holding what the
blocks name: ``runs/kings`` (the tests' tiny trained run), ``scene`` (a COLMAP scene directory), and a
list ``images`` of photos (the one name the README leaves to the reader)."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from PIL import Image

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOCS = ("README.md", "docs/own_scene.md")


def python_blocks(path: str) -> list[str]:
    with open(os.path.join(REPO, path), encoding="utf-8") as f:
        return re.findall(r"^```python\n(.*?)^```", f.read(), flags=re.M | re.S)


def _scene(root) -> None:
    """A COLMAP scene directory (``images/``, ``sparse/0``) from pycolmap's synthetic dataset."""
    pycolmap = pytest.importorskip("pycolmap")
    pycolmap.set_random_seed(0)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_frames_per_rig, options.num_points3D = 1, 12, 200
    options.camera_model_id = pycolmap.CameraModelId.PINHOLE
    options.camera_params = [500.0, 500.0, 320.0, 240.0]
    options.camera_width, options.camera_height = 640, 480
    model = pycolmap.synthesize_dataset(options)
    for i, image in enumerate(sorted(model.images.values(), key=lambda im: im.image_id)):
        image.name = f"walk/img{i:03d}.jpg"
        os.makedirs(root / "images" / "walk", exist_ok=True)
        Image.fromarray(np.full((480, 640, 3), 30 + 15 * i, np.uint8)).save(root / "images" / image.name)
    os.makedirs(root / "sparse" / "0")
    model.write(str(root / "sparse" / "0"))


def test_the_documents_have_python_blocks():
    assert all(python_blocks(doc) for doc in DOCS)


@pytest.mark.slow
@pytest.mark.xdist_group("tiny_scene")
def test_every_python_block_runs_as_written(uninterrupted, tmp_path, monkeypatch):
    (tmp_path / "runs").mkdir()
    os.symlink(uninterrupted, tmp_path / "runs" / "kings")
    _scene(tmp_path / "scene")
    images = []
    for i in range(3):
        images.append(str(tmp_path / f"photo{i}.jpg"))
        Image.fromarray(np.random.default_rng(i).integers(0, 255, (120, 160, 3), dtype=np.uint8)).save(images[-1])
    monkeypatch.chdir(tmp_path)
    for doc in DOCS:
        for i, block in enumerate(python_blocks(doc)):
            namespace = {"images": images, "__name__": "__doc_snippet__"}
            exec(compile(block, f"{doc}, Python block {i + 1}", "exec"), namespace)
