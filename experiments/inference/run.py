"""A trained run, restored once for every use: ``evaluate``, ``localize``, ``experiments.load_run``,
``export`` and the studies.

    run = experiments.load_run("runs/kings", checkpoint="best")
    positions, quaternions = run.localize(images)   # (B, 3) world metres, (B, 4) camera-to-world (w, x, y, z)
    motors = run.motors(images)                     # (B, 8) the network's raw motors (training target space)
    positions, quaternions, sigmas = run.localize(images, tta=5, uncertainty=True)
    ensemble = experiments.load_run(["runs/kings_s0", "runs/kings_s1", "runs/kings_s2"])  # same interface

:func:`restore` reads and checks the run's config (``experiments.core.config_check``), configures the
runtime, restores the checkpoint on this process's devices and reads the stored position normalisation
and input format: a :class:`Run`. ``lam`` is the config's. A run predicts prepared images with
``posenet.forward.make_inference_fn`` (folded BatchNorm, the platform's fastest kernels; the values
of ``posenet.steps.inference_step``); ``experiments.evaluation.predictions`` runs the same restored state
through ``posenet.steps.eval_step`` over a dataset split. Both combine views and members with
``experiments.inference.estimate``.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Sequence

import jax
import ml_collections
import numpy as np
import PIL.Image
from absl import logging

from datasets import sources, targets, transforms
from datasets.colmap_scene import colmap_model
from experiments.core import config_check, rundir, runtime, sharding
from experiments.inference import ensemble, estimate
from experiments.inference.localizer import Image, Localizer, read_image_bytes
from posenet import forward


@dataclasses.dataclass
class Run(Localizer):
    """A restored run (:func:`restore`), ready for inference (see the module docstring).

    Attributes:
      workdir: the run directory (absolute).
      config: the run's config (``config.json``), checked.
      state: the restored train state, replicated on ``mesh`` (inference uses its EMA parameters when the
        run kept them).
      normalization: world metres <-> the network's target space (the run's ``position_normalization.json``).
      input_format: ``{"short_side", "jpeg_quality"}`` of the dataset's stored frames.
      checkpoint: which checkpoint was restored ("best", "latest" or a step), and ``step`` its step.
      mesh: the device mesh ``state`` lives on.
      batch_size: images per jitted call.
      convolutions: the kernels of :func:`posenet.forward.make_inference_fn` (one of
        ``posenet.forward.CONVOLUTIONS``; "auto": the fastest measured for the dtype and platform).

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
    mesh: Any = None
    batch_size: int = 32
    convolutions: str = "auto"

    def __post_init__(self):
        # Folded BatchNorm and the platform's fastest kernels, the values of posenet.steps.inference_step.
        self._step_fn = forward.make_inference_fn(self.state, self.convolutions)
        self._transform = transforms.eval_transform(self.config)
        # A user's scene whose photos were undistorted: new photos are undistorted with its camera too.
        scene = self.config.manual_dir if str(self.config.dataset).startswith("colmap_scene") else None
        self._undistort = colmap_model.photo_undistorter(scene) if scene else None

    @property
    def lam(self) -> float:
        """The run's 1D-Up radius (units of the target space), from its config."""
        return float(self.config.lam)

    @property
    def image_size(self) -> int:
        return int(self.config.image_size)

    @property
    def learned_variance(self) -> bool:
        """Whether the run's head predicts a motor variance (``config.model.uncertainty``)."""
        return self.config.model.uncertainty != "none"

    @property
    def description(self) -> str:
        return f"{self.workdir} ({self.checkpoint} checkpoint, step {self.step})"

    def estimator(self, tta: int = 1) -> str | None:
        """``"tta"`` for ``tta > 1``, else ``"learned"`` for a run with a learned variance, else None (the
        order of ``estimate.primary``)."""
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

    def stored_pixels(self, image: Image) -> tuple[np.ndarray, tuple[int, int], str]:
        """``(rgb, size, where)``: ``image`` as the dataset stores a frame, before JPEG (upright RGB uint8
        ``(H, W, 3)``, undistorted for a user's undistorted scene, shorter side ``input_format["short_side"]``),
        the size ``(W, H)`` of the photo as given, and its name for messages. The refinement's query."""
        data, where = read_image_bytes(image)
        upright = sources.decode_image(data, where=where)
        given = upright.size
        if self._undistort is not None:
            upright = PIL.Image.fromarray(self._undistort(np.asarray(upright)))
        size = sources.resized_size(upright.width, upright.height, int(self.input_format["short_side"]))
        if size != upright.size:
            upright = upright.resize(size, PIL.Image.Resampling.BICUBIC)
        return np.asarray(upright, np.uint8), given, where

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
        position, quaternion = estimate.decode(motors, self.lam)
        return self.normalization.decode(position.astype(np.float64)), quaternion.astype(np.float64)

    def estimate(self, views: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
        """The poses of prepared ``views`` (one ``(B, S, S, 3)`` array per test-time view): one view as
        :meth:`predict` gives it (and a learned variance's sigmas); several combined
        (``estimate.combine``: their mean on the motor manifold and their spread)."""
        outs = [self.predict(v) for v in views]
        if len(outs) > 1:
            return self.estimate_members([np.stack([o["motor"] for o in outs])])
        out = outs[0]
        if "log_variance" in out:
            out.update(estimate.learned(out["motor"], out["log_variance"], self.lam, self.normalization.scale))
        return out


def restore(workdir, checkpoint: str | int | None = "best", batch_size: int = 32, convolutions: str = "auto",
            configure_runtime: bool = True) -> Run:
    """Restores the run in ``workdir`` (see the module docstring).

    Args:
      workdir: an ``experiments.train`` run directory.
      checkpoint: "best" (falls back to the latest when the run has none), "latest", a step, or None for
        the run's ``config.eval_checkpoint``.
      batch_size: images per jitted call of :meth:`Run.predict`.
      convolutions: the inference kernels (``posenet.forward.CONVOLUTIONS``).
      configure_runtime: apply the run's runtime settings (``experiments.core.runtime``); the members of an
        ensemble after the first do not.

    Raises:
      ValueError: not a run directory (names the missing file), an invalid run config, no such checkpoint,
        or a checkpoint that does not fit the run's network.
    """
    workdir = os.path.abspath(os.fspath(workdir))
    if not os.path.isdir(workdir):
        raise ValueError(f"{workdir}: no such run directory (the --workdir of an experiments.train run)")
    config = rundir.read_config(workdir)
    config_check.check(config)
    if configure_runtime:
        runtime.configure(config)
    mesh = sharding.make_mesh()
    template = jax.device_put(rundir.template_state(config), sharding.replicated(mesh))
    which = config.eval_checkpoint if checkpoint is None else checkpoint
    state, _, step, kind = rundir.restore(workdir, template, which, config.checkpoint_keep)
    run = Run(workdir, config, state, rundir.read_normalization(workdir), rundir.read_input_format(workdir),
              str(kind), int(step), mesh, int(batch_size), convolutions)
    logging.info("restored %s (%s checkpoint, step %d): %s, lam %g", workdir, kind, step, config.dataset, run.lam)
    return run


def restore_members(workdirs: Sequence[str], checkpoint: str | int | None = "best", batch_size: int = 32,
                    convolutions: str = "auto") -> list[Run]:
    """Each run of ``workdirs`` restored (:func:`restore`; the runtime configured by the first), checked to
    agree on what a motor means and how an image is prepared (``ensemble.check_members``)."""
    runs = [restore(w, checkpoint, batch_size, convolutions, configure_runtime=i == 0) for i, w in enumerate(workdirs)]
    if len(runs) > 1:
        ensemble.check_members(runs)
    return runs


def load_run(workdir, checkpoint: str | int | None = "best", batch_size: int = 32, convolutions: str = "auto"):
    """Loads the run in ``workdir`` for inference: a :class:`Run`, or for a list of several run directories
    an :class:`experiments.inference.ensemble.Ensemble` of them (one config with other seeds). Arguments
    and errors as :func:`restore` and :func:`restore_members`."""
    if isinstance(workdir, (list, tuple)):
        runs = restore_members(list(workdir), checkpoint, batch_size, convolutions)
        return runs[0] if len(runs) == 1 else ensemble.Ensemble(runs)
    return restore(workdir, checkpoint, batch_size, convolutions)
