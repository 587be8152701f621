"""A trained run as a Python object: load it, prepare images as the evaluation does, predict camera poses.

    run = experiments.load_run("runs/kings", checkpoint="best")
    positions, quaternions = run.localize(images)   # (B, 3) world metres, (B, 4) camera-to-world (w, x, y, z)
    motors = run.motors(images)                     # (B, 8) the network's raw motors (training target space)

``images``: a sequence of file paths, encoded image bytes, or uint8 arrays ``(H, W)``, ``(H, W, 3)`` or
``(H, W, 4)``, of any size. Each is prepared exactly as the evaluation pipeline prepares a stored test
frame (``datasets.transforms.prepare_photo``: upright RGB, shorter side resized to the dataset's, the
dataset's JPEG round trip, then the run's ``preprocessing``, ``image_size`` and centre crop or squash).
Predictions run jitted in batches of ``batch_size`` (the last one padded, never dropped).

Test-time augmentation (``tta=K``): the motors predicted for the first K views of
``datasets.transforms.VIEW_POSITIONS`` (view 0 is the plain evaluation input; the others are crops, or
squashed boxes, at other positions; no flips, which no camera pose produces) are averaged on the motor
manifold with ``cga.mean``. Sequence smoothing (``sequence_smoothing=W``, frames in the order given,
one walk): each frame's motor is replaced by the ``cga.mean`` of the motors in a window of W frames
centred on it (truncated at the ends). Both decode the averaged motor with ``cga.pose_from_motor``.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import os
from typing import Any, Iterable, Sequence, Union

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging

import cga
from datasets import labels as labels_lib
from datasets import sources, targets, transforms
from experiments import config_check, rundir, runtime
from posenet import inference as posenet_inference

Image = Union[str, os.PathLike, bytes, np.ndarray]


def read_image_bytes(image: Image) -> tuple[bytes, str]:
    """``(encoded bytes, name for messages)`` of a path, bytes or uint8 array.

    Raises:
      ValueError: a missing file, or an array that is not uint8 ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``.
    """
    if isinstance(image, (str, os.PathLike)):
        path = os.fspath(image)
        if not os.path.isfile(path):
            raise ValueError(f"{path}: no such image file")
        with open(path, "rb") as f:
            return f.read(), path
    if isinstance(image, bytes):
        return image, "<image bytes>"
    array = np.asarray(image)
    if array.dtype != np.uint8 or not (array.ndim == 2 or (array.ndim == 3 and array.shape[-1] in (3, 4))):
        raise ValueError(f"image array: expected uint8 (H, W), (H, W, 3) or (H, W, 4), got {array.dtype} "
                         f"{array.shape}")
    return sources.png_bytes(array), f"<image array {array.shape}>"


def average_views(motors: np.ndarray) -> np.ndarray:
    """``(K, B, 8)`` motors of K views of B images -> ``(B, 8)``: their ``cga.mean`` on the manifold."""
    return np.asarray(cga.mean(jnp.asarray(motors), axis=0).coeffs)


def smooth_sequence(motors: np.ndarray, window: int) -> np.ndarray:
    """``(N, 8)`` motors of consecutive frames -> ``(N, 8)``: each the ``cga.mean`` of the ``window`` frames
    centred on it (fewer at the ends). ``window <= 1`` returns the motors unchanged."""
    motors = np.asarray(motors)
    if window <= 1 or len(motors) < 2:
        return motors
    half = window // 2
    offsets = np.arange(-half, window - half)
    index = np.arange(len(motors))[:, None] + offsets[None, :]
    weights = ((index >= 0) & (index < len(motors))).astype(motors.dtype)
    windows = motors[np.clip(index, 0, len(motors) - 1)]  # (N, window, 8); out-of-range frames weigh 0
    return np.asarray(cga.mean(jnp.asarray(windows), weights=jnp.asarray(weights), axis=1).coeffs)


@dataclasses.dataclass
class Run:
    """A trained run, ready for inference (see the module docstring). Build it with :func:`load_run`.

    Attributes:
      workdir: the run directory.
      config: the run's config (``config.json``).
      state: the restored train state (inference uses its EMA parameters when the run kept them).
      normalization: world metres <-> the network's target space.
      input_format: ``{"short_side", "jpeg_quality"}`` of the dataset's stored frames.
      checkpoint: which checkpoint was restored ("best", "latest" or a step), and ``step`` its step.
      batch_size: images per jitted call.
      convolutions: the kernels of :func:`posenet.inference.make_inference_fn` (one of
        ``posenet.inference.CONVOLUTIONS``; "auto": the fastest measured for the dtype and platform).
    """

    workdir: str
    config: ml_collections.ConfigDict
    state: Any
    normalization: targets.PositionNormalization
    input_format: dict[str, int]
    checkpoint: str
    step: int
    batch_size: int = 32
    convolutions: str = "auto"

    def __post_init__(self):
        # Folded BatchNorm and the platform's fastest kernels, same values as posenet.train.inference_step.
        self._step_fn = posenet_inference.make_inference_fn(self.state, self.convolutions)
        self._transform = transforms.eval_transform(self.config)

    @property
    def lam(self) -> float:
        """The run's 1D-Up radius (metres of the target space)."""
        return float(self.config.lam)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    def prepare(self, images: Sequence[Image], view: int = 0) -> np.ndarray:
        """Network inputs float32 ``(B, S, S, 3)`` of ``images`` (test-time view ``view``; 0 = evaluation)."""
        out = np.zeros((len(images), self.image_size, self.image_size, 3), np.float32)
        for k, image in enumerate(images):
            data, where = read_image_bytes(image)
            out[k] = transforms.prepare_photo(data, self._transform, where=where, view=view, **self.input_format)
        return out

    def predict(self, prepared: np.ndarray) -> dict[str, np.ndarray]:
        """Prepared inputs ``(B, S, S, 3)`` -> ``motor`` ``(B, 8)`` (target space), ``position`` ``(B, 3)``
        (world metres) and ``quaternion`` ``(B, 4)`` (camera-to-world, ``w >= 0``), float64 poses."""
        prepared = np.asarray(prepared, np.float32)
        if prepared.ndim != 4 or prepared.shape[1:] != (self.image_size, self.image_size, 3):
            raise ValueError(f"prepared images: expected (B, {self.image_size}, {self.image_size}, 3), got "
                             f"{prepared.shape}")
        parts = []
        for start in range(0, len(prepared), self.batch_size):
            chunk = prepared[start : start + self.batch_size]
            padded = chunk
            if len(chunk) < self.batch_size:  # the last partial batch, padded with zeros (never dropped)
                padded = np.zeros((self.batch_size,) + chunk.shape[1:], np.float32)
                padded[: len(chunk)] = chunk
            out = jax.device_get(self._step_fn(padded))
            parts.append({k: np.asarray(v)[: len(chunk)] for k, v in out.items()})
        joined = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {
            "pred_motor": np.zeros((0, 8)), "pred_position": np.zeros((0, 3)), "pred_orientation": np.zeros((0, 4))}
        return {
            "motor": joined["pred_motor"],
            "position": self.normalization.decode(joined["pred_position"].astype(np.float64)),
            "quaternion": joined["pred_orientation"].astype(np.float64),
        }

    def pose(self, motors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Motors ``(B, 8)`` in the target space -> world positions ``(B, 3)`` m and quaternions ``(B, 4)``."""
        position, quaternion = cga.pose_from_motor(jnp.asarray(motors, jnp.float32), self.lam)
        return (self.normalization.decode(np.asarray(position, np.float64)),
                np.asarray(quaternion, np.float64))

    def motors(self, images: Sequence[Image], tta: int = 1) -> np.ndarray:
        """The network's motors ``(B, 8)`` for ``images``, averaged over ``tta`` views (see the module)."""
        check_tta(tta)
        views = [self.predict(self.prepare(images, view))["motor"] for view in range(tta)]
        return views[0] if tta == 1 else average_views(np.stack(views))

    def localize(self, images: Sequence[Image], tta: int = 1,
                 sequence_smoothing: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Camera poses of ``images``: positions ``(B, 3)`` (camera centres, world, metres) and quaternions
        ``(B, 4)`` (camera-to-world ``(w, x, y, z)``, ``w >= 0``), float64."""
        check_tta(tta)
        if tta == 1 and sequence_smoothing <= 1:
            out = self.predict(self.prepare(images))
            return out["position"], out["quaternion"]
        return self.pose(smooth_sequence(self.motors(images, tta), sequence_smoothing))


    def localize_files(self, paths: Sequence[str], tta: int = 1, sequence_smoothing: int = 0,
                       skip_unreadable: bool = False, progress: bool = False):
        """:meth:`localize` for image files, batch by batch: returns ``(kept paths, positions (N, 3),
        quaternions (N, 4), motors (N, 8))``. With ``skip_unreadable`` an unreadable file is logged, counted
        and left out; otherwise the first one raises ValueError naming it."""
        check_tta(tta)
        kept, motors, positions, quaternions, skipped = [], [], [], [], 0
        chunks = list(iter_chunks(list(paths), self.batch_size))
        if progress:
            from tqdm import tqdm

            chunks = tqdm(chunks, unit="batch", desc="localize")
        for chunk in chunks:
            prepared, names = [], []
            for path in chunk:
                try:
                    prepared.append(self.prepare([path])[0])
                except ValueError as err:
                    if not skip_unreadable:
                        raise
                    logging.warning("skipping an unreadable image: %s", err)
                    skipped += 1
                    continue
                names.append(path)
            if not names:
                continue
            out = self.predict(np.stack(prepared))
            views = [out["motor"]] + [self.predict(self.prepare(names, view))["motor"] for view in range(1, tta)]
            kept += names
            motors.append(views[0] if tta == 1 else average_views(np.stack(views)))
            positions.append(out["position"])
            quaternions.append(out["quaternion"])
        if skipped:
            logging.warning("skipped %d of %d images (unreadable)", skipped, len(paths))
        if not kept:
            return [], np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 8), np.float32)
        motors = np.concatenate(motors)
        if tta == 1 and sequence_smoothing <= 1:
            return kept, np.concatenate(positions), np.concatenate(quaternions), motors
        smoothed = smooth_sequence(motors, sequence_smoothing)
        return (kept, *self.pose(smoothed), smoothed)


def check_tta(tta: int) -> None:
    """Raises ValueError unless ``1 <= tta <= len(VIEW_POSITIONS)``."""
    if not 1 <= tta <= len(transforms.VIEW_POSITIONS):
        raise ValueError(f"tta: expected 1 to {len(transforms.VIEW_POSITIONS)} views, got {tta}")


def load_run(workdir: str, checkpoint: str | int | None = "best", batch_size: int = 32,
             convolutions: str = "auto") -> Run:
    """Loads the run in ``workdir`` for inference.

    Args:
      workdir: an ``experiments.train`` run directory.
      checkpoint: "best" (falls back to the latest when the run has no best one), "latest", a step, or
        None for the run's ``config.eval_checkpoint``.
      batch_size: images per jitted call.
      convolutions: the inference kernels (``posenet.inference.CONVOLUTIONS``; "auto" picks the fastest
        measured: XLA's Eigen convolutions for float32 on CPU, see docs/2026-12-cpu-performance.md).

    Raises:
      ValueError: not a run directory (names the missing file), an invalid run config, no such checkpoint,
        or a checkpoint that does not fit the run's network.
    """
    workdir = os.path.abspath(os.fspath(workdir))
    if not os.path.isdir(workdir):
        raise ValueError(f"{workdir}: no such run directory (the --workdir of an experiments.train run)")
    config = rundir.read_config(workdir)
    config_check.validate(config)
    runtime.configure(config)
    which = config.eval_checkpoint if checkpoint is None else checkpoint
    state, _, step, kind = rundir.restore(workdir, rundir.template_state(config), which, config.checkpoint_keep)
    run = Run(workdir, config, state, rundir.read_normalization(workdir), rundir.read_input_format(workdir), kind,
              int(step), int(batch_size), convolutions)
    logging.info("loaded %s (%s checkpoint, step %d): %s, lam %g", workdir, kind, step, config.dataset, run.lam)
    return run


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def expand_images(arguments: list[str]) -> list[str]:
    """The image files named by ``arguments``: files as given, directories' image files and glob matches
    sorted in natural order (``frame2`` before ``frame10``).

    Raises:
      ValueError: an argument that is neither a file, a directory nor a glob matching something.
    """
    files = []
    for argument in arguments:
        if os.path.isfile(argument):
            files.append(argument)
        elif os.path.isdir(argument):
            found = [os.path.join(argument, n) for n in os.listdir(argument) if n.lower().endswith(IMAGE_SUFFIXES)]
            if not found:
                raise ValueError(f"--images={argument}: the directory holds no image files ({', '.join(IMAGE_SUFFIXES)})")
            files += sorted(found, key=labels_lib.natural_key)
        else:
            matches = [m for m in glob.glob(argument, recursive=True) if os.path.isfile(m)]
            if not matches:
                raise ValueError(f"--images={argument}: no such file, and no file matches it as a glob")
            files += sorted(matches, key=labels_lib.natural_key)
    return files


def write_poses(path: str, images: list[str], positions, quaternions, motors=None) -> None:
    """The ``--format=poses`` CSV (optionally with the motor coefficients)."""
    header = ["image_path", "x", "y", "z", "qw", "qx", "qy", "qz"]
    columns = [positions, quaternions]
    if motors is not None:
        header += [f"motor_{b}" for b in cga.MOTOR_BLADE_NAMES]
        columns.append(motors)
    table = np.concatenate([np.asarray(c, np.float64) for c in columns], axis=1)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for image, row in zip(images, table):
            writer.writerow([image] + [f"{v:.9g}" for v in row])


def write_cambridge(path: str, images: list[str], positions, quaternions) -> None:
    """Cambridge Landmarks' label layout: ``X Y Z`` camera centre, ``W P Q R`` world-to-camera quaternion."""
    world_to_camera = labels_lib.conjugate(quaternions)
    with open(path, "w") as f:
        f.write("\n".join(labels_lib.CAMBRIDGE_HEADER) + "\n")
        for image, t, q in zip(images, positions, world_to_camera):
            f.write(" ".join([image] + [f"{v:.6f}" for v in (*t, *q)]) + "\n")


def iter_chunks(items: Sequence[Any], size: int) -> Iterable[Sequence[Any]]:
    """Consecutive slices of ``items`` of ``size`` (the last one shorter)."""
    for start in range(0, len(items), size):
        yield items[start : start + size]
