"""What a run and an ensemble of runs share as localizers: camera poses of images, with an uncertainty.

A :class:`Localizer` (``experiments.inference.run.Run``, ``experiments.inference.ensemble.Ensemble``)
prepares images (``prepare``), estimates their poses from the prepared test-time views (``estimate``,
through ``experiments.inference.estimate.combine``) and decodes motors (``pose``); this base class turns
that into :meth:`Localizer.localize`, :meth:`Localizer.localize_files` and :meth:`Localizer.motors`.

``images``: a sequence of file paths, encoded image bytes, or uint8 arrays ``(H, W)``, ``(H, W, 3)`` or
``(H, W, 4)``, of any size, each prepared exactly as the evaluation prepares a stored test frame
(``datasets.transforms.prepare_photo``).
"""

from __future__ import annotations

import os
from typing import Any, Iterable, Sequence, Union

import numpy as np
from absl import logging
from tqdm import tqdm

from datasets import sources, transforms
from experiments.inference import estimate
from experiments.refinement import features as features_lib
from experiments.refinement import refine as refine_lib

Image = Union[str, os.PathLike, bytes, np.ndarray]
SIGMAS = estimate.SIGMAS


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


def check_tta(tta: int) -> None:
    """Raises ValueError unless ``1 <= tta <= len(VIEW_POSITIONS)``."""
    if not 1 <= tta <= len(transforms.VIEW_POSITIONS):
        raise ValueError(f"tta: expected 1 to {len(transforms.VIEW_POSITIONS)} views, got {tta}")


def iter_chunks(items: Sequence[Any], size: int) -> Iterable[Sequence[Any]]:
    """Consecutive slices of ``items`` of ``size`` (the last one shorter)."""
    for start in range(0, len(items), size):
        yield items[start : start + size]


class Localizer:
    """Poses of images, with an uncertainty when an estimator is on (see the module docstring).

    Subclasses define ``prepare(images, view)`` (network inputs ``(B, S, S, 3)``), ``estimate(views)``
    (the prepared inputs of each test-time view -> ``{"motor" (B, 8) target space, "position" (B, 3)
    world metres, "quaternion" (B, 4)}``, plus :data:`SIGMAS` ``(B,)`` when :meth:`estimator` is not
    None), ``pose(motors)``, ``estimator(tta)`` (``"ensemble"``, ``"tta"``, ``"learned"`` or None),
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
        """The network's motors ``(B, 8)`` for ``images``, averaged over ``tta`` views."""
        check_tta(tta)
        return self.estimate([self.prepare(images, view) for view in range(tta)])["motor"]

    def localize(self, images: Sequence[Image], tta: int = 1, sequence_smoothing: int = 0,
                 uncertainty: bool = False, refine=None, intrinsics=None, refine_frames: int | None = None,
                 refine_min_inliers: int | None = None):
        """Camera poses of ``images``: positions ``(B, 3)`` (camera centres, world, metres) and quaternions
        ``(B, 4)`` (camera-to-world ``(w, x, y, z)``, ``w >= 0``), float64. ``tta=K``: K test-time views
        averaged on the motor manifold; ``sequence_smoothing=W``: each pose the ``cga.mean`` of a window of
        W images (in the order given, one walk). ``uncertainty=True`` adds a third item,
        ``{"position_sigma_m" (B,), "rotation_sigma_deg" (B,)}``: the predicted RMS errors of
        :meth:`estimator` (ValueError without one).

        ``refine=MAP_DIR`` (a map of ``experiments.build_map``, or a loaded
        ``experiments.refinement.refine.Map``) refines each pose on it (:meth:`refine_poses`;
        ``intrinsics``, ``refine_frames`` and ``refine_min_inliers`` as there): the poses returned are the
        refined ones where refined, the regressed ones exactly elsewhere, and the third item is
        :meth:`refine_poses`' dict (``refined``, ``inliers``, ``seconds``; with ``uncertainty`` the
        sigmas of each pose returned: the refinement's where refined, :meth:`estimator`'s elsewhere)."""
        check_tta(tta)
        if uncertainty:
            self.require_estimator(tta, sequence_smoothing)
        out = self.estimate([self.prepare(images, view) for view in range(tta)])
        position, quaternion = out["position"], out["quaternion"]
        if sequence_smoothing > 1:
            position, quaternion = self.pose(estimate.smooth(out["motor"], sequence_smoothing))
        sigmas = {k: out[k] for k in SIGMAS} if uncertainty else None
        if refine is not None:
            done = self.refine_poses(images, position, quaternion, refine, intrinsics, refine_frames,
                                     refine_min_inliers, sigmas)
            return done.pop("position"), done.pop("quaternion"), done
        if not uncertainty:
            return position, quaternion
        return position, quaternion, sigmas

    def refine_poses(self, images: Sequence[Image], position: np.ndarray, quaternion: np.ndarray, refine,
                     intrinsics=None, refine_frames: int | None = None, refine_min_inliers: int | None = None,
                     sigmas: dict | None = None) -> dict[str, np.ndarray]:
        """The regressed poses (``position`` ``(B, 3)`` m, ``quaternion`` ``(B, 4)``) of ``images`` refined on
        the map ``refine`` (``experiments.refinement.refine``): each image prepared as the map's frames were
        stored (:meth:`stored_pixels`); its camera ``intrinsics`` (``(fx, fy, cx, cy)`` px of the photo as
        given, one for all or ``(B, 4)``), else the map's camera of the prepared size (ValueError naming
        ``--intrinsics`` when there is none); ``refine_frames`` / ``refine_min_inliers`` in place of
        ``config.refinement.frames`` / ``min_inliers``.

        Returns ``position`` ``(B, 3)``, ``quaternion`` ``(B, 4)`` (the regressed rows exactly where kept),
        ``refined`` ``(B,)`` bool, ``inliers`` ``(B,)`` int, ``seconds`` ``(B,)`` (each image's refinement);
        with ``sigmas`` (the regressed poses' :data:`SIGMAS`) also :data:`SIGMAS` of the poses returned."""
        map_ = refine_lib.load(refine)
        settings = refine_lib.Settings.of(self.config.refinement, refine_frames, refine_min_inliers)
        given = None if intrinsics is None else np.broadcast_to(np.asarray(intrinsics, np.float64), (len(images), 4))
        greys, cameras = [], []
        for k, image in enumerate(images):
            rgb, size, where = self.stored_pixels(image)
            prepared_size = (rgb.shape[1], rgb.shape[0])
            cameras.append(refine_lib.query_intrinsics(map_, prepared_size, None if given is None else given[k], size,
                                                       where))
            greys.append(features_lib.grey_of(rgb))
        done = refine_lib.refine(map_, greys, np.array(cameras).reshape(-1, 4), position, quaternion, settings)
        out = {k: done[k] for k in ("position", "quaternion", "refined", "inliers", "seconds")}
        if sigmas is not None:
            for key in SIGMAS:
                out[key] = np.where(done["refined"], done[key], np.asarray(sigmas[key], np.float64))
        return out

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
        for chunk in (tqdm(chunks, unit="batch", desc="localize") if progress else chunks):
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
            motors = estimate.smooth(motors, sequence_smoothing)
            position, quaternion = self.pose(motors)
        result = (kept, position, quaternion, motors)
        return result + ({k: out[k] for k in SIGMAS},) if uncertainty else result

    def estimate_members(self, members_views: Sequence[np.ndarray], log_variance=None) -> dict[str, np.ndarray]:
        """:meth:`estimate`'s dict from the motors ``(V, B, 8)`` of each member's views
        (``estimate.combine``): the combined motor, decoded by :meth:`pose`, and the primary estimator's
        :data:`SIGMAS`."""
        motor, sigmas = estimate.combine(members_views, self.lam, self.normalization.scale, log_variance)
        position, quaternion = self.pose(motor)
        out = {"motor": motor, "position": position, "quaternion": quaternion}
        chosen = estimate.primary(sigmas)
        if chosen is not None:
            out.update(sigmas[chosen])
        return out
