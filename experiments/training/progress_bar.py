"""The training progress bar: tqdm on process 0 when ``config.progress_bar``, else nothing."""

from __future__ import annotations

import jax
from tqdm import tqdm


class ProgressBar:
    """Step count, epoch, loss, images/s and ETA of one run; every method is a no-op when disabled."""

    def __init__(self, enabled: bool, total: int, initial: int):
        self._bar = None
        if enabled and jax.process_index() == 0:
            self._bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, smoothing=0.1)

    def update(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def describe(self, epoch: int, loss: float, images_per_s: float) -> None:
        if self._bar is not None:
            self._bar.set_postfix(epoch=epoch, loss=f"{loss:.4g}", img_s=f"{images_per_s:.1f}", refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
