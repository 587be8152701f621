"""An ensemble of trained runs: one config trained with several seeds, used as one localizer.

    ensemble = experiments.load_run(["runs/a_s0", "runs/a_s1", "runs/a_s2"])
    positions, quaternions, sigmas = ensemble.localize(images, uncertainty=True)

Each member predicts the motor of every image (and of each test-time view with ``tta > 1``); the
members' view-averaged motors are combined (``experiments.inference.estimate.combine``): the pose is their
``cga.mean``, the uncertainty (``"ensemble"``) their RMS spread about it, ``position_sigma_m`` in metres
and ``rotation_sigma_deg`` the geodesic angle in degrees. Members must agree on what a motor means
(dataset, lam, normalisation) and on how an image is prepared, which :func:`check_members` checks.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from experiments.inference.localizer import Localizer

AGREED_FIELDS = ("dataset", "lam", "image_size", "preprocessing", "channel_order", "position_normalization")


def check_members(runs: Sequence) -> None:
    """Raises ValueError for fewer than 2 runs (``experiments.inference.run.Run``), or naming the first
    member that differs from the first run in :data:`AGREED_FIELDS`, its position normalisation
    (``datasets.targets.PositionNormalization.matches``) or its stored input format."""
    if len(runs) < 2:
        raise ValueError(f"an ensemble needs at least 2 runs, got {len(runs)}")
    first = runs[0]
    for run in runs[1:]:
        for field in AGREED_FIELDS:
            if run.config[field] != first.config[field]:
                raise ValueError(f"ensemble member {run.workdir}: config.{field} = {run.config[field]!r}, but "
                                 f"{first.workdir} has {first.config[field]!r}; members must be one config with "
                                 "other seeds")
        if not run.normalization.matches(first.normalization):
            raise ValueError(f"ensemble member {run.workdir}: position normalisation {run.normalization.to_dict()}, "
                             f"but {first.workdir} has {first.normalization.to_dict()} (other training frames?)")
        if dict(run.input_format) != dict(first.input_format):
            raise ValueError(f"ensemble member {run.workdir}: stored frames {run.input_format}, but {first.workdir} "
                             f"has {first.input_format}")


class Ensemble(Localizer):
    """Several restored runs as one localizer (see the module docstring).

    Attributes: ``members`` (the runs; the first one prepares the images and decodes the poses), and the
    first member's ``config``, ``lam``, ``normalization``, ``image_size`` and ``batch_size``.
    """

    def __init__(self, members: Sequence):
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

    def stored_pixels(self, image):
        return self.members[0].stored_pixels(image)

    def estimate(self, views: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
        """:meth:`experiments.inference.localizer.Localizer.estimate`: every member's motors of every view,
        combined (their mean pose and spread)."""
        return self.estimate_members([np.stack([m.predict(v)["motor"] for v in views]) for m in self.members])
