"""The "your own scene" path measured against ground truth, on photos rendered from the synthetic courtyard.

:data:`CAPTURES` are rendered walks of several kinds (other lanes, directions, speeds, more turning of the
head), so that ``reconstruct``'s defaults are chosen on more than one walk. :func:`render_capture` renders
one as a user's photos (``DIR/<walk>/frameNNNNN.jpg``); :func:`check` reconstructs them
(``experiments.own_scene.reconstruction``), aligns the recovered camera centres to the renderer's by a
similarity (Umeyama) and returns the registered share, the pieces before and after joining, the median
position error (m and share of the walk's extent) and the median rotation error. :func:`store_rotated`
rewrites photos as a phone stores them: pixels turned, an EXIF Orientation tag that turns them back.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import time

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from datasets.colmap_scene import colmap_model
from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb
from datasets.synthetic_scene import trajectories
from experiments.own_scene import reconstruction


@dataclasses.dataclass(frozen=True)
class Capture:
    """A rendered capture: the courtyard's training ``walks`` (a second walk: the frames of its way back
    nearest the first's stretch), ``frames`` in all, ``density`` times the dataset's frames a metre,
    the look-around (yaw) swings ``look_around`` times the dataset's, rendered ``upscale`` times 455x256."""

    walks: tuple[str, ...] = ("train_02",)
    frames: int = 150
    density: float = 3.0
    look_around: float = 1.0
    upscale: int = 1


CAPTURES = {
    "lane2": Capture(("train_02",)),  # the walk the first defaults were measured on
    "lane2_both_ways": Capture(("train_02", "train_12"), frames=300),
    "lane5_back": Capture(("train_15",)),  # another lane, walked the other way
    "lane8_outer": Capture(("train_08",)),
    "lane0_fast": Capture(("train_00",), density=1.5),  # twice the speed: half the frames a metre
    "lane4_turning": Capture(("train_04",), look_around=2.0),  # the head turns twice as far
}


def capture_poses(capture: Capture) -> dict[str, dict]:
    """The capture's photos and their true poses: ``{name: {"position", "orientation"}}`` (camera-to-world,
    ``(w, x, y, z)``, metres), names ``<walk>/frameNNNNN.jpg`` in walk order."""
    base = ssb.COURTYARD.trajectory
    walk = dataclasses.replace(base, train_frames=int(base.train_frames * capture.density),
                               yaw_amp=tuple(a * capture.look_around for a in base.yaw_amp))
    sequences = {s.name: s for s in trajectories.make_sequences(walk)["train"]}
    per_walk = capture.frames // len(capture.walks)
    stretch = sequences[capture.walks[0]].positions[:per_walk]
    truth = {}
    for k, name in enumerate(capture.walks):
        seq = sequences[name]
        chosen = range(min(per_walk, len(seq.positions)))
        if k:  # the frames of the way back nearest the stretch walked out, in walk order
            distance = np.min(np.linalg.norm(seq.positions[:, None, :2] - stretch[None, :, :2], axis=-1), axis=1)
            chosen = sorted(np.argsort(distance, kind="stable")[:per_walk])
        for i in chosen:
            truth[f"{name}/frame{i:05d}.jpg"] = {"position": seq.positions[i].tolist(),
                                                 "orientation": seq.quaternions[i].tolist(),
                                                 "rotation": seq.rotations[i]}
    return truth


def render_capture(out_dir: str, capture: Capture) -> dict[str, dict]:
    """Renders the photos into ``out_dir``; returns their true poses (:func:`capture_poses`, without the
    rotation matrices)."""
    config = dataclasses.replace(ssb.COURTYARD, width=ssb.COURTYARD.width * capture.upscale,
                                 height=ssb.COURTYARD.height * capture.upscale)
    truth = capture_poses(capture)
    positions = np.array([t["position"] for t in truth.values()])
    rotations = np.array([t.pop("rotation") for t in truth.values()])
    for file, image in zip(truth, ssb.render_frames(config, positions, rotations)):
        path = os.path.join(out_dir, file)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        buffer = io.BytesIO()
        Image.fromarray(np.asarray(image)).save(buffer, format="JPEG", quality=95)
        with open(path, "wb") as f:
            f.write(buffer.getvalue())
    return truth


# The stored pixels of a photo whose EXIF Orientation is the key: the upright picture turned by the
# inverse of what a viewer applies (PIL's ImageOps.exif_transpose).
_STORED = {3: Image.Transpose.ROTATE_180, 6: Image.Transpose.ROTATE_90, 8: Image.Transpose.ROTATE_270}


def store_rotated(path: str, orientation: int) -> None:
    """Rewrites the upright JPEG ``path`` as a phone stores a turned photo: pixels turned, EXIF
    Orientation ``orientation`` (3, 6 or 8) that turns them back."""
    with Image.open(path) as image:
        stored = image.transpose(_STORED[orientation])
    exif = Image.Exif()
    exif[0x0112] = orientation
    stored.save(path, format="JPEG", quality=95, exif=exif.tobytes())


def aligned_errors(scene_dir: str, truth: dict[str, dict], model_dir: str | None = None) -> dict:
    """The recovered poses (of the scene's model, or of the model in ``model_dir``) against ``truth`` after the least-squares similarity of the camera centres:
    median position error (m and a fraction of the walk's extent, the diagonal of its bounding box) and
    median rotation error (deg) after the rotation fitted to the orientations; ``alignments_differ_deg`` is
    the angle between that rotation and the position similarity's."""
    frames, _, _ = colmap_model.read_model_frames(model_dir) if model_dir else colmap_model.read_frames(scene_dir)
    names = [f.name for f in frames]
    recovered = np.array([f.position for f in frames])
    true = np.array([truth[n]["position"] for n in names])
    s, r, t = reconstruction.similarity(recovered, true)
    moved = s * recovered @ r.T + t
    position_error = np.linalg.norm(moved - true, axis=1)
    extent = float(np.linalg.norm(np.ptp(np.array([v["position"] for v in truth.values()]), axis=0)))

    def rotation(q):
        return Rotation.from_quat(np.r_[q[1:], q[:1]])

    # Rotations are compared after the rotation that best maps the recovered orientations onto the true
    # ones (the chordal mean of R_true R_rec^T): camera centres along one walk are nearly collinear, which
    # leaves the positions' alignment free to turn about the walk by a degree or two.
    recovered_r = [rotation(f.orientation) for f in frames]
    true_r = [rotation(np.array(truth[n]["orientation"])) for n in names]
    u, _, vt = np.linalg.svd(sum(t_.as_matrix() @ r_.as_matrix().T for t_, r_ in zip(true_r, recovered_r)))
    align = Rotation.from_matrix(u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt)
    rotation_error = [np.degrees(((align * r_).inv() * t_).magnitude()) for r_, t_ in zip(recovered_r, true_r)]
    positions_turn = np.degrees((Rotation.from_matrix(r) * align.inv()).magnitude())
    return {"registered": len(frames), "scale": s, "extent_m": extent,
            "median_position_error_m": float(np.median(position_error)),
            "median_position_error_fraction": float(np.median(position_error) / extent),
            "median_rotation_error_deg": float(np.median(rotation_error)),
            "alignments_differ_deg": float(positions_turn)}


def _first_mapping(scene: str) -> str | None:
    """The folder of the largest piece of the first mapping (``colmap/sparse/<k>``), or None."""
    import pycolmap

    root = os.path.join(scene, "colmap", "sparse")
    if not os.path.isdir(root):
        return None
    sizes = {d: pycolmap.Reconstruction(os.path.join(root, d)).num_reg_images() for d in os.listdir(root)}
    return os.path.join(root, max(sizes, key=sizes.get)) if sizes else None


def check(out_dir: str, capture: Capture, camera_model: str = "PINHOLE", matcher: str = "auto",
          scale_from_truth: bool = False, **options) -> dict:
    """Renders ``capture`` into ``out_dir/photos``, reconstructs it into ``out_dir/scene`` (``options``:
    more arguments of ``reconstruction.reconstruct``) and aligns (see the module docstring); writes and
    returns ``out_dir/check.json``."""
    t0 = time.perf_counter()
    truth = render_capture(os.path.join(out_dir, "photos"), capture)
    rendered = time.perf_counter() - t0
    scale_from = None
    if scale_from_truth:
        first, last = sorted(truth)[0], sorted(truth)[-1]
        metres = float(np.linalg.norm(np.subtract(truth[first]["position"], truth[last]["position"])))
        scale_from = (first, last, metres)
    report = reconstruction.reconstruct(os.path.join(out_dir, "photos"), os.path.join(out_dir, "scene"),
                                        camera_model=camera_model, matcher=matcher, scale_from=scale_from, **options)
    result = {"capture": dataclasses.asdict(capture), "frames": len(truth), "render_seconds": rendered,
              "registered_share": report["registered"] / len(truth),
              "report": {k: v for k, v in report.items() if k not in ("image_names", "source_names")},
              **aligned_errors(os.path.join(out_dir, "scene"), truth)}
    first = _first_mapping(os.path.join(out_dir, "scene"))
    if first and report["joining"]["tried"]:  # how the largest piece before joining compared with the truth
        result["before_joining"] = aligned_errors(os.path.join(out_dir, "scene"), truth, first)
    with open(os.path.join(out_dir, "check.json"), "w") as f:
        json.dump(result, f, indent=2)
    return result
