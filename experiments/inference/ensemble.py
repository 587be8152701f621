"""An ensemble of trained runs: one config trained with several seeds, used as one localizer.

    ensemble = experiments.load_run(["runs/a_s0", "runs/a_s1", "runs/a_s2"])
    positions, quaternions, sigmas = ensemble.localize(images, uncertainty=True)

Each member predicts the motor of every image (averaged over its test-time views with ``tta > 1``); the
pose is their ``cga.mean`` and the uncertainty their RMS spread about it
(``posenet.uncertainty.ensemble_pose``: ``position_sigma_m`` in metres, ``rotation_sigma_deg`` the
geodesic angle in degrees). Members must agree on what a motor means (dataset, lam, normalisation) and
on how an image is prepared, which :func:`check_members` checks.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from experiments.inference.localizer import Localizer, Run, spread_estimate

AGREED_FIELDS = ("dataset", "lam", "image_size", "preprocessing", "channel_order", "position_normalization")


def check_agree(first: str, first_config, first_norm, other: str, other_config, other_norm) -> None:
    """Raises ValueError naming run ``other`` and the field where it differs from run ``first`` in
    :data:`AGREED_FIELDS` or in its position normalisation (``datasets.targets.PositionNormalization``)."""
    for field in AGREED_FIELDS:
        if other_config[field] != first_config[field]:
            raise ValueError(f"ensemble member {other}: config.{field} = {other_config[field]!r}, but {first} has "
                             f"{first_config[field]!r}; members must be one config with other seeds")
    same = np.allclose(other_norm.mean, first_norm.mean, atol=1e-9) and np.isclose(other_norm.scale, first_norm.scale)
    if not same:
        raise ValueError(f"ensemble member {other}: position normalisation {other_norm.to_dict()}, but {first} has "
                         f"{first_norm.to_dict()} (other training frames?)")


def check_members(runs: Sequence[Run]) -> None:
    """Raises ValueError for fewer than 2 runs, or naming the first member that differs from the first run
    (:func:`check_agree`, or in its stored input format)."""
    if len(runs) < 2:
        raise ValueError(f"an ensemble needs at least 2 runs, got {len(runs)}")
    first = runs[0]
    for run in runs[1:]:
        check_agree(first.workdir, first.config, first.normalization, run.workdir, run.config, run.normalization)
        if dict(run.input_format) != dict(first.input_format):
            raise ValueError(f"ensemble member {run.workdir}: stored frames {run.input_format}, but {first.workdir} "
                             f"has {first.input_format}")


class Ensemble(Localizer):
    """Several :class:`experiments.inference.localizer.Run` s as one localizer (see the module docstring).

    Attributes: ``members`` (the runs; the first one prepares the images and decodes the poses), and the
    first member's ``config``, ``lam``, ``normalization``, ``image_size`` and ``batch_size``.
    """

    def __init__(self, members: Sequence[Run]):
        check_members(members)
        self.members = list(members)
        first = self.members[0]
        self.config, self.normalization, self.batch_size = first.config, first.normalization, first.batch_size

    @property
    def lam(self) -> float:
        return self.members[0].lam

    @property
    def image_size(self) -> int:
        return self.members[0].image_size

    @property
    def workdir(self) -> list[str]:
        return [m.workdir for m in self.members]

    @property
    def description(self) -> str:
        return f"an ensemble of {len(self.members)} runs ({', '.join(m.description for m in self.members)})"

    def estimator(self, tta: int = 1) -> str:
        """Always ``"ensemble"``: the members' spread (about the mean of their view-averaged motors)."""
        return "ensemble"

    def prepare(self, images, view: int = 0) -> np.ndarray:
        return self.members[0].prepare(images, view)

    def pose(self, motors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.members[0].pose(motors)

    def member_motors(self, views: Sequence[np.ndarray]) -> np.ndarray:
        """``(K, B, 8)``: each member's motors of the prepared ``views``, averaged over the views."""
        return np.stack([m.estimate(views)["motor"] for m in self.members])

    def estimate(self, views: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
        """:meth:`experiments.inference.localizer.Localizer.estimate`: the members' mean pose and their spread."""
        return spread_estimate(self, self.member_motors(views), self.normalization.scale)
