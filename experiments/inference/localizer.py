"""A trained run as a Python object: load it, prepare images as the evaluation does, predict camera poses.

    run = experiments.load_run("runs/kings", checkpoint="best")
    positions, quaternions = run.localize(images)   # (B, 3) world metres, (B, 4) camera-to-world (w, x, y, z)
    motors = run.motors(images)                     # (B, 8) the network's raw motors (training target space)
    positions, quaternions, sigmas = run.localize(images, tta=5, uncertainty=True)
    ensemble = experiments.load_run(["runs/kings_s0", "runs/kings_s1", "runs/kings_s2"])  # same interface

``images``: a sequence of file paths, encoded image bytes, or uint8 arrays ``(H, W)``, ``(H, W, 3)`` or
``(H, W, 4)``, of any size, each prepared exactly as the evaluation prepares a stored test frame
(``datasets.transforms.prepare_photo``); predictions run jitted in batches (the last one padded).

Test-time augmentation (``tta=K``): the motors of the first K views of
``datasets.transforms.VIEW_POSITIONS`` (view 0 the plain input, the others crops or squashed boxes at
other positions) are averaged on the motor manifold with ``cga.mean``. Sequence smoothing (``sequence_smoothing=W``, frames in the order given,
one walk): each frame's motor is replaced by the ``cga.mean`` of the motors in a window of W frames
centred on it (truncated at the ends). Both decode the averaged motor with ``cga.pose_from_motor``.

Uncertainty (``uncertainty=True``; :data:`SIGMAS`, predicted RMS errors in metres and degrees): the
members' spread for an ensemble (``experiments.inference.ensemble``), the views' spread with ``tta > 1``, or a
learned variance (``config.model.uncertainty = "motor_variance"``); see docs/uncertainty.md.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Iterable, Sequence, Union

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging

import cga
from datasets import sources, targets, transforms
from datasets.colmap_scene import colmap_model
from experiments.core import config_check
from experiments.core import rundir
from experiments.core import runtime
from posenet import inference as posenet_inference
from posenet import uncertainty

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


SIGMAS = ("position_sigma_m", "rotation_sigma_deg")  # the uncertainty of every pose (issue 26)


class Localizer:
    """What a :class:`Run` and an :class:`experiments.inference.ensemble.Ensemble` share: poses of images, with an
    uncertainty when an estimator is on.

    Subclasses define ``prepare(images, view)`` (network inputs ``(B, S, S, 3)``), ``estimate(views)``
    (a list of the prepared inputs of each test-time view -> ``{"motor" (B, 8) target space, "position"
    (B, 3) world metres, "quaternion" (B, 4)}``, plus :data:`SIGMAS` ``(B,)`` when :meth:`estimator` is
    not None), ``pose(motors)``, ``estimator(tta)`` (``"ensemble"``, ``"tta"``, ``"learned"`` or None),
    ``batch_size`` and ``description``.
    """

    def require_estimator(self, tta: int, sequence_smoothing: int) -> str:
        """The estimator ``uncertainty=True`` uses; ValueError when there is none or smoothing is on."""
        if sequence_smoothing > 1:
            raise ValueError("uncertainty=True with sequence_smoothing > 1: a smoothed pose has no estimator here; "
                             "smooth without it, or ask for the uncertainty of the unsmoothed poses")
        estimator = self.estimator(tta)
        if estimator is None:
            raise ValueError(f"{self.description}: no uncertainty estimator is on: use tta > 1 (test-time views), "
                             "several runs (load_run([DIR, ...]), an ensemble) or a run trained with "
                             "config.model.uncertainty = 'motor_variance'")
        return estimator

    def motors(self, images: Sequence[Image], tta: int = 1) -> np.ndarray:
        """The network's motors ``(B, 8)`` for ``images``, averaged over ``tta`` views (see the module)."""
        check_tta(tta)
        return self.estimate([self.prepare(images, view) for view in range(tta)])["motor"]

    def localize(self, images: Sequence[Image], tta: int = 1, sequence_smoothing: int = 0,
                 uncertainty: bool = False):
        """Camera poses of ``images``: positions ``(B, 3)`` (camera centres, world, metres) and quaternions
        ``(B, 4)`` (camera-to-world ``(w, x, y, z)``, ``w >= 0``), float64. ``uncertainty=True`` adds a third
        item, ``{"position_sigma_m" (B,), "rotation_sigma_deg" (B,)}``: the predicted RMS errors of
        :meth:`estimator` (ValueError without one)."""
        check_tta(tta)
        if uncertainty:
            self.require_estimator(tta, sequence_smoothing)
        out = self.estimate([self.prepare(images, view) for view in range(tta)])
        position, quaternion = out["position"], out["quaternion"]
        if sequence_smoothing > 1:
            position, quaternion = self.pose(smooth_sequence(out["motor"], sequence_smoothing))
        if not uncertainty:
            return position, quaternion
        return position, quaternion, {k: out[k] for k in SIGMAS}

    def localize_files(self, paths: Sequence[str], tta: int = 1, sequence_smoothing: int = 0,
                       skip_unreadable: bool = False, progress: bool = False, uncertainty: bool = False):
        """:meth:`localize` for image files, batch by batch: returns ``(kept paths, positions (N, 3),
        quaternions (N, 4), motors (N, 8))``, and with ``uncertainty`` a fifth item, the :data:`SIGMAS`
        ``(N,)`` dict. With ``skip_unreadable`` an unreadable file is logged, counted and left out; otherwise
        the first one raises ValueError naming it."""
        check_tta(tta)
        if uncertainty:
            self.require_estimator(tta, sequence_smoothing)
        kept, parts, skipped = [], [], 0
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
            if names:
                kept += names
                parts.append(self.estimate([np.stack(prepared)] + [self.prepare(names, v) for v in range(1, tta)]))
        if skipped:
            logging.warning("skipped %d of %d images (unreadable)", skipped, len(paths))
        if not kept:
            empty = ([], np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 8), np.float32))
            return empty + ({k: np.zeros((0,)) for k in SIGMAS},) if uncertainty else empty
        out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        motors, position, quaternion = out["motor"], out["position"], out["quaternion"]
        if sequence_smoothing > 1:
            motors = smooth_sequence(motors, sequence_smoothing)
            position, quaternion = self.pose(motors)
        result = (kept, position, quaternion, motors)
        return result + ({k: out[k] for k in SIGMAS},) if uncertainty else result


@dataclasses.dataclass
class Run(Localizer):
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

    Its uncertainty (:meth:`estimator`): the spread of the test-time views with ``tta > 1``, else the
    learned variance of a run trained with ``config.model.uncertainty = "motor_variance"``.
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
        # A user's scene whose photos were undistorted: new photos are undistorted with its camera too.
        scene = self.config.manual_dir if str(self.config.dataset).startswith("colmap_scene") else None
        self._undistort = colmap_model.photo_undistorter(scene) if scene else None

    @property
    def lam(self) -> float:
        """The run's 1D-Up radius (metres of the target space)."""
        return float(self.config.lam)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    @property
    def learned_variance(self) -> bool:
        """Whether the run's head predicts a motor variance (``config.model.uncertainty``)."""
        return self.config.model.get("uncertainty", "none") != "none"

    @property
    def description(self) -> str:
        return f"{self.workdir} ({self.checkpoint} checkpoint, step {self.step})"

    def estimator(self, tta: int = 1) -> str | None:
        """``"tta"`` for ``tta > 1``, else ``"learned"`` for a run with a learned variance, else None."""
        return "tta" if tta > 1 else ("learned" if self.learned_variance else None)

    def prepare(self, images: Sequence[Image], view: int = 0) -> np.ndarray:
        """Network inputs float32 ``(B, S, S, 3)`` of ``images`` (test-time view ``view``; 0 = evaluation)."""
        out = np.zeros((len(images), self.image_size, self.image_size, 3), np.float32)
        for k, image in enumerate(images):
            data, where = read_image_bytes(image)
            if self._undistort is not None:
                upright = np.asarray(sources.decode_image(data, where=where))
                data = sources.png_bytes(self._undistort(upright))
            out[k] = transforms.prepare_photo(data, self._transform, where=where, view=view, **self.input_format)
        return out

    def predict(self, prepared: np.ndarray) -> dict[str, np.ndarray]:
        """Prepared inputs ``(B, S, S, 3)`` -> ``motor`` ``(B, 8)`` (target space), ``position`` ``(B, 3)``
        (world metres) and ``quaternion`` ``(B, 4)`` (camera-to-world, ``w >= 0``), float64 poses; and
        ``log_variance`` ``(B, 8)`` (coefficient units squared, natural log) with a learned variance."""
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
        if not parts:
            empty = {"pred_motor": (0, 8), "pred_position": (0, 3), "pred_orientation": (0, 4)}
            parts = [{k: np.zeros(shape, np.float32) for k, shape in empty.items()}]
            if self.learned_variance:
                parts[0]["pred_log_variance"] = np.zeros((0, 8), np.float32)
        joined = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        out = {
            "motor": joined["pred_motor"],
            "position": self.normalization.decode(joined["pred_position"].astype(np.float64)),
            "quaternion": joined["pred_orientation"].astype(np.float64),
        }
        if "pred_log_variance" in joined:
            out["log_variance"] = joined["pred_log_variance"]
        return out

    def pose(self, motors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Motors ``(B, 8)`` in the target space -> world positions ``(B, 3)`` m and quaternions ``(B, 4)``."""
        position, quaternion = cga.pose_from_motor(jnp.asarray(motors, jnp.float32), self.lam)
        return (self.normalization.decode(np.asarray(position, np.float64)),
                np.asarray(quaternion, np.float64))

    def estimate(self, views: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
        """The poses of prepared ``views`` (one ``(B, S, S, 3)`` array per test-time view): one view as
        :meth:`predict` gives it; several averaged on the motor manifold. With :meth:`estimator` on, also
        :data:`SIGMAS` ``(B,)``: the views' spread (``posenet.uncertainty.ensemble_pose``) or the learned
        variance's predicted RMS errors (:func:`learned_sigmas`)."""
        if len(views) == 1:
            out = self.predict(views[0])
            if "log_variance" in out:
                out.update(learned_sigmas(out["motor"], out["log_variance"], self.lam, self.normalization.scale))
            return out
        motors = np.stack([self.predict(v)["motor"] for v in views])
        return spread_estimate(self, motors, self.normalization.scale)


def learned_sigmas(motors, log_variance, lam: float, scale: float) -> dict[str, np.ndarray]:
    """:data:`SIGMAS` ``(B,)`` of a learned variance: ``posenet.uncertainty.predicted_error_quantiles``'
    RMS errors of motors ``(B, 8)`` with log-variances ``(B, 8)``, positions times ``scale`` (metres per
    target-space unit)."""
    out = uncertainty.predicted_error_quantiles(jnp.asarray(motors, jnp.float32), jnp.asarray(log_variance), lam,
                                                levels=())
    return {"position_sigma_m": np.asarray(out["position_sigma_m"], np.float64) * scale,
            "rotation_sigma_deg": np.asarray(out["rotation_sigma_deg"], np.float64)}


def spread_estimate(localizer: Localizer, motors: np.ndarray, scale: float) -> dict[str, np.ndarray]:
    """``(K, B, 8)`` motors of K views or members -> :meth:`Localizer.estimate`'s dict: their mean motor
    decoded by ``localizer.pose`` and :data:`SIGMAS`, their RMS spread about it (positions times
    ``scale``)."""
    mean, position_sigma, rotation_sigma = uncertainty.ensemble_pose(jnp.asarray(motors, jnp.float32),
                                                                     localizer.lam)
    mean = np.asarray(mean)
    position, quaternion = localizer.pose(mean)
    return {"motor": mean, "position": position, "quaternion": quaternion,
            "position_sigma_m": np.asarray(position_sigma, np.float64) * scale,
            "rotation_sigma_deg": np.asarray(rotation_sigma, np.float64)}


def check_tta(tta: int) -> None:
    """Raises ValueError unless ``1 <= tta <= len(VIEW_POSITIONS)``."""
    if not 1 <= tta <= len(transforms.VIEW_POSITIONS):
        raise ValueError(f"tta: expected 1 to {len(transforms.VIEW_POSITIONS)} views, got {tta}")


def load_run(workdir, checkpoint: str | int | None = "best", batch_size: int = 32,
             convolutions: str = "auto"):
    """Loads the run in ``workdir`` for inference: a :class:`Run`, or for a list of several run directories
    an :class:`experiments.inference.ensemble.Ensemble` of them (one config with other seeds).

    Args:
      workdir: an ``experiments.train`` run directory, or a list of them.
      checkpoint: "best" (falls back to the latest when the run has no best one), "latest", a step, or
        None for the run's ``config.eval_checkpoint``.
      batch_size: images per jitted call.
      convolutions: the inference kernels (``posenet.inference.CONVOLUTIONS``; "auto" picks the fastest
        measured: XLA's Eigen convolutions for float32 on CPU, see docs/2026-12-cpu-performance.md).

    Raises:
      ValueError: not a run directory (names the missing file), an invalid run config, no such checkpoint,
        or a checkpoint that does not fit the run's network; for an ensemble, members that differ in
        what their poses mean (``experiments.inference.ensemble.check_members``).
    """
    if isinstance(workdir, (list, tuple)):
        runs = [load_run(w, checkpoint, batch_size, convolutions) for w in workdir]
        if len(runs) == 1:
            return runs[0]
        from experiments.inference import ensemble

        return ensemble.Ensemble(runs)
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


def iter_chunks(items: Sequence[Any], size: int) -> Iterable[Sequence[Any]]:
    """Consecutive slices of ``items`` of ``size`` (the last one shorter)."""
    for start in range(0, len(items), size):
        yield items[start : start + size]
