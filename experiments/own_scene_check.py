"""``python -m experiments.own_scene_check --out=DIR [--frames=300 --walks=2 --density=3]``: the "your own
scene" path measured against ground truth, without a download.

Renders ``--frames`` frames of the synthetic courtyard along ``--walks`` training walks (a lane walked both
ways), ``--density`` times as densely as the dataset's walks, as if they were a user's photos
(``DIR/photos/<walk>/frameNNNNN.jpg``), reconstructs them with :func:`experiments.reconstruction.reconstruct`
(``DIR/scene``), aligns the recovered camera centres to the renderer's by a similarity (Umeyama) and
writes ``DIR/check.json``: registered count, pieces, the median position error as a fraction of the walk's
extent and in metres (after alignment), the median rotation error, and the times. Then ``colmap_scene``
can be built from ``DIR/scene`` and trained like any scene (``configs/own_scene.py``; docs/own_scene.md).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os

import numpy as np
from absl import app, flags
from PIL import Image
from scipy.spatial.transform import Rotation

from experiments import reconstruction

_OUT = flags.DEFINE_string("out", None, "Directory for the photos, the scene and check.json.")
_FRAMES = flags.DEFINE_integer("frames", 300, "Frames rendered in all.")
_WALKS = flags.DEFINE_integer("walks", 2, "Training walks they come from (1: one walk; 2: a lane both ways).")
_DENSITY = flags.DEFINE_float("density", 3.0, "Frames this many times as dense along a walk as the dataset's.")
_CAMERA = flags.DEFINE_enum("camera_model", "PINHOLE", list(reconstruction.CAMERA_MODELS), "Camera to estimate.")
_MATCHER = flags.DEFINE_enum("matcher", "auto", list(reconstruction.MATCHERS), "Matcher (see experiments.reconstruct).")
_METRIC = flags.DEFINE_bool("scale_from_truth", False, "Make the model metric with --scale_from on the first and "
                             "last photo and their true distance, as a user with one measured distance would.")
_UPSCALE = flags.DEFINE_integer("upscale", 1, "Render at this multiple of the dataset's 455x256 (photos are larger).")


def render_walks(out_dir: str, frames: int, walks: int = 2, density: float = 3.0, upscale: int = 1) -> dict[str, dict]:
    """Renders the photos; returns ``{name: {"position", "orientation"}}`` (camera-to-world, wxyz, metres).

    The walks are the courtyard's lane 2 walked one way (``train_02``, its first ``frames / walks``
    frames) and back (``train_12``, as many frames over the same stretch of the lane, walked the other
    way), at ``density`` times the dataset's frames a metre.
    """
    from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb
    from datasets.synthetic_scene import trajectories

    config = dataclasses.replace(ssb.COURTYARD, width=ssb.COURTYARD.width * upscale,
                                 height=ssb.COURTYARD.height * upscale)
    denser = dataclasses.replace(config.trajectory, train_frames=int(config.trajectory.train_frames * density))
    sequences = {s.name: s for s in trajectories.make_sequences(denser)["train"]}
    names = ["train_02", "train_12"][:walks]
    per_walk = frames // len(names)
    stretch = sequences["train_02"].positions[:per_walk]
    truth, positions, rotations, files = {}, [], [], []
    for walk in names:
        seq = sequences[walk]
        chosen = range(min(per_walk, len(seq.positions)))
        if walk != "train_02":  # the frames of the way back nearest the stretch walked out, in walk order
            distance = np.min(np.linalg.norm(seq.positions[:, None, :2] - stretch[None, :, :2], axis=-1), axis=1)
            chosen = sorted(np.argsort(distance, kind="stable")[:per_walk])
        for i in chosen:
            name = f"{walk}/frame{i:05d}.jpg"
            truth[name] = {"position": seq.positions[i].tolist(), "orientation": seq.quaternions[i].tolist()}
            positions.append(seq.positions[i])
            rotations.append(seq.rotations[i])
            files.append(name)
    for name, image in zip(files, ssb.render_frames(config, np.array(positions), np.array(rotations))):
        path = os.path.join(out_dir, name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        buffer = io.BytesIO()
        Image.fromarray(np.asarray(image)).save(buffer, format="JPEG", quality=95)
        with open(path, "wb") as f:
            f.write(buffer.getvalue())
    return truth


def aligned_errors(scene_dir: str, truth: dict[str, dict]) -> dict:
    """The recovered poses against ``truth`` after the least-squares similarity of the camera centres:
    median position error (m and a fraction of the walk's extent, the diagonal of its bounding box) and
    median rotation error (deg) after the rotation fitted to the orientations; ``alignments_differ_deg`` is
    the angle between that rotation and the position similarity's."""
    from datasets.colmap_scene import colmap_model

    frames, _, _ = colmap_model.read_frames(scene_dir)
    names = [f.name for f in frames]
    recovered = np.array([f.position for f in frames])
    true = np.array([truth[n]["position"] for n in names])
    s, r, t = reconstruction.umeyama(recovered, true)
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


def check(out_dir: str, frames: int, walks: int, density: float, camera_model: str = "PINHOLE",
          matcher: str = "auto", upscale: int = 1, scale_from_truth: bool = False) -> dict:
    """Renders, reconstructs and aligns (see the module docstring); writes and returns ``check.json``."""
    import time

    t0 = time.perf_counter()
    truth = render_walks(os.path.join(out_dir, "photos"), frames, walks, density, upscale)
    rendered = time.perf_counter() - t0
    scale_from = None
    if scale_from_truth:
        first, last = sorted(truth)[0], sorted(truth)[-1]
        metres = float(np.linalg.norm(np.subtract(truth[first]["position"], truth[last]["position"])))
        scale_from = (first, last, metres)
    report = reconstruction.reconstruct(os.path.join(out_dir, "photos"), os.path.join(out_dir, "scene"),
                                        camera_model=camera_model, matcher=matcher, scale_from=scale_from)
    result = {"frames": len(truth), "walks": walks, "density": density, "upscale": upscale, "render_seconds": rendered,
              "report": {k: v for k, v in report.items() if k != "image_names"},
              **aligned_errors(os.path.join(out_dir, "scene"), truth)}
    with open(os.path.join(out_dir, "check.json"), "w") as f:
        json.dump(result, f, indent=2)
    return result


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    result = check(_OUT.value, _FRAMES.value, _WALKS.value, _DENSITY.value, _CAMERA.value, _MATCHER.value,
                   _UPSCALE.value, _METRIC.value)
    print(reconstruction.describe(result["report"] | {"image_names": []}, os.path.join(_OUT.value, "scene")))
    print(f"aligned to the renderer: {result['registered']} of {result['frames']} frames, median position error "
          f"{result['median_position_error_m']:.3f} m ({100 * result['median_position_error_fraction']:.2f} % of the "
          f"{result['extent_m']:.1f} m extent), median rotation error {result['median_rotation_error_deg']:.2f}°")


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
