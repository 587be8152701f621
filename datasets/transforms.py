"""What an image becomes before the network sees it: decode, crop or squash, colour jitter, value range.

Plain Pillow and NumPy, so that it runs in grain worker processes without JAX. One transform serves
training (random crop, jitter) and evaluation (centre crop), for the stored images of every dataset
(shorter side 256 pixels, ``datasets.features``).
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
from PIL import Image, ImageEnhance

PREPROCESSING_MODES = ("inception", "paper")


@dataclasses.dataclass(frozen=True)
class ImageTransform:
    """Decode + crop/resize + colour jitter + value range, for one frame.

    Attributes:
      image_size: output side ``S`` (pixels).
      preprocessing: ``"inception"``: random ``S x S`` crop (training) / centre crop (evaluation) of the
        stored image, values to ``[-1, 1]`` (what the ImageNet weights expect); ``"paper"``: the authors'
        notebook, the whole image squashed to ``S x S`` (aspect not kept, no crop), per-image min-max to
        ``[0, 1]``.
      color_jitter: strength ``s`` of random brightness, contrast and saturation factors in ``[1-s, 1+s]``
        (training only; 0 = off).
      train: random crop + jitter if True, deterministic centre crop otherwise.
    """

    image_size: int
    preprocessing: str
    color_jitter: float
    train: bool

    @property
    def deterministic(self) -> bool:
        """True when the output depends on the image alone (no random crop, no jitter), so it can be cached:
        evaluation, or training with ``"paper"`` preprocessing and no colour jitter."""
        return not self.train or (self.preprocessing == "paper" and self.color_jitter == 0)

    def __post_init__(self):
        if self.preprocessing not in PREPROCESSING_MODES:
            raise ValueError(f"config.preprocessing: expected one of {PREPROCESSING_MODES}, got {self.preprocessing!r}")
        if not 0.0 <= self.color_jitter < 1.0:
            raise ValueError(f"config.color_jitter: expected 0 <= s < 1, got {self.color_jitter}")

    def __call__(self, jpeg: bytes, rng: np.random.Generator | None, where: str = "") -> np.ndarray:
        """Encoded image bytes -> float32 ``(S, S, 3)``; ``rng`` is needed when ``train``; ``where`` names
        the frame in error messages."""
        image = Image.open(io.BytesIO(jpeg)).convert("RGB")
        size = self.image_size
        if self.preprocessing == "paper":
            image = image.resize((size, size), Image.Resampling.BILINEAR)
        else:
            width, height = image.size
            if width < size or height < size:
                raise ValueError(f"{where}: image {width}x{height} is smaller than the {size}x{size} crop")
            if self.train:
                left = int(rng.integers(0, width - size + 1))
                top = int(rng.integers(0, height - size + 1))
            else:
                left, top = (width - size) // 2, (height - size) // 2
            image = image.crop((left, top, left + size, top + size))
        if self.train and self.color_jitter > 0:
            image = color_jitter(image, rng, self.color_jitter)
        pixels = np.asarray(image, np.float32)
        if self.preprocessing == "paper":
            low, high = float(pixels.min()), float(pixels.max())
            return (pixels - low) / (high - low) if high > low else np.zeros_like(pixels)
        return pixels * np.float32(2.0 / 255.0) - np.float32(1.0)


def color_jitter(image: Image.Image, rng: np.random.Generator, strength: float) -> Image.Image:
    """Random brightness, contrast and saturation of an RGB image, factors uniform in ``[1-s, 1+s]``.

    Brightness scales the pixels, contrast blends with the mean grey level, saturation with the grey image
    (Pillow's ``ImageEnhance``, on uint8; results clipped to [0, 255]).
    """
    brightness, contrast, saturation = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
    image = ImageEnhance.Brightness(image).enhance(brightness)
    image = ImageEnhance.Contrast(image).enhance(contrast)
    return ImageEnhance.Color(image).enhance(saturation)


def train_transform(config) -> ImageTransform:
    """The training transform of ``config`` (``image_size``, ``preprocessing``, ``color_jitter``)."""
    return ImageTransform(int(config.image_size), config.preprocessing, float(config.color_jitter), train=True)


def eval_transform(config) -> ImageTransform:
    """The evaluation transform of ``config``: centre crop or squash, no jitter."""
    return ImageTransform(int(config.image_size), config.preprocessing, 0.0, train=False)
