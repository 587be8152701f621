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

from datasets import sources

PREPROCESSING_MODES = ("inception", "paper")
#: Channel order of the network input: "rgb", or "bgr" as the notebook's cv2.imread gives.
CHANNEL_ORDERS = ("rgb", "bgr")

# Test-time views (``ImageTransform.view``): fractional positions of the view inside the image, the plain
# evaluation view first. "inception" crops the S x S window there (training crops cover the whole range);
# "paper" squashes a box of PAPER_VIEW_FRACTION of the frame there. No flips: a mirrored image is the view
# of no camera pose, so a flip does not preserve the label.
VIEW_POSITIONS = ((0.5, 0.5), (0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75),
                  (0.5, 0.25), (0.5, 0.75), (0.25, 0.5), (0.75, 0.5))
PAPER_VIEW_FRACTION = 0.92


@dataclasses.dataclass(frozen=True)
class ImageTransform:
    """Decode + crop/resize + colour jitter + value range, for one frame.

    Attributes:
      image_size: output side ``S`` (pixels).
      preprocessing: one of :data:`PREPROCESSING_MODES`. ``"inception"``: random ``S x S`` crop (training)
        / centre crop (evaluation) of the stored image, values to ``[-1, 1]`` (what the ImageNet weights
        expect); ``"paper"``: the authors' notebook, the whole image squashed to ``S x S`` (aspect not kept,
        no crop), per-image min-max to ``[0, 1]``.
      color_jitter: strength ``s`` in ``[0, 1)`` of random brightness, contrast and saturation factors in
        ``[1-s, 1+s]`` (training only; 0 = off).
      train: random crop + jitter if True, deterministic centre crop otherwise.
      channel_order: one of :data:`CHANNEL_ORDERS`, ``"rgb"`` or ``"bgr"`` (the channels reversed last, as
        the notebook's ``cv2.imread``).

    The values come from a run config, which ``experiments.core.config_check`` has validated.
    """

    image_size: int
    preprocessing: str
    color_jitter: float
    train: bool
    channel_order: str = "rgb"

    @property
    def deterministic(self) -> bool:
        """True when the output depends on the image alone (no random crop, no jitter), so it can be cached:
        evaluation, or training with ``"paper"`` preprocessing and no colour jitter."""
        return not self.train or (self.preprocessing == "paper" and self.color_jitter == 0)

    def __call__(self, jpeg: bytes, rng: np.random.Generator | None, where: str = "") -> np.ndarray:
        """Encoded image bytes -> float32 ``(S, S, 3)``; ``rng`` is needed when ``train``; ``where`` names
        the frame in error messages."""
        image = Image.open(io.BytesIO(jpeg)).convert("RGB")
        size = self.image_size
        if self.preprocessing == "paper":
            image = image.resize((size, size), Image.Resampling.BILINEAR)
        else:
            width, height = self._check_crop(image, where)
            if self.train:
                left = int(rng.integers(0, width - size + 1))
                top = int(rng.integers(0, height - size + 1))
            else:
                left, top = (width - size) // 2, (height - size) // 2
            image = image.crop((left, top, left + size, top + size))
        if self.train and self.color_jitter > 0:
            image = color_jitter(image, rng, self.color_jitter)
        return self._scale(image)

    def view(self, jpeg: bytes, index: int, where: str = "") -> np.ndarray:
        """Test-time view ``index`` (0 .. ``len(VIEW_POSITIONS) - 1``) of an evaluation transform, float32
        ``(S, S, 3)``: view 0 is exactly ``self(jpeg, None)``; the others are the crops (or the squashed
        boxes) at ``VIEW_POSITIONS[index]``, the kind of shift training crops make."""
        if self.train:
            raise ValueError("test-time views are views of an evaluation transform (train=False)")
        if not 0 <= index < len(VIEW_POSITIONS):
            raise ValueError(f"view index must be in [0, {len(VIEW_POSITIONS)}), got {index}")
        if index == 0:
            return self(jpeg, None, where)
        image = Image.open(io.BytesIO(jpeg)).convert("RGB")
        fx, fy = VIEW_POSITIONS[index]
        size = self.image_size
        if self.preprocessing == "paper":
            box_w, box_h = round(image.width * PAPER_VIEW_FRACTION), round(image.height * PAPER_VIEW_FRACTION)
            left, top = round(fx * (image.width - box_w)), round(fy * (image.height - box_h))
            image = image.crop((left, top, left + box_w, top + box_h)).resize((size, size), Image.Resampling.BILINEAR)
        else:
            width, height = self._check_crop(image, where)
            left, top = round(fx * (width - size)), round(fy * (height - size))
            image = image.crop((left, top, left + size, top + size))
        return self._scale(image)

    def _check_crop(self, image: Image.Image, where: str) -> tuple[int, int]:
        width, height = image.size
        if width < self.image_size or height < self.image_size:
            raise ValueError(f"{where}: image {width}x{height} is smaller than the {self.image_size}x"
                             f"{self.image_size} crop")
        return width, height

    def _scale(self, image: Image.Image) -> np.ndarray:
        pixels = np.asarray(image, np.float32)
        if self.channel_order == "bgr":
            pixels = np.ascontiguousarray(pixels[..., ::-1])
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


def prepare_photo(data: bytes, transform: ImageTransform, *, short_side: int, jpeg_quality: int, where: str,
                  view: int = 0) -> np.ndarray:
    """An image file (any size, any format PIL reads) -> float32 ``(S, S, 3)`` network input, exactly as the
    evaluation pipeline prepares a stored test frame: ``sources.encode_frame`` (what the builders store:
    upright RGB, shorter side ``short_side``, JPEG ``jpeg_quality``), then ``transform.view(..., view)``
    (view 0: the evaluation transform itself)."""
    stored = sources.encode_frame(data, where=where, short_side=short_side, jpeg_quality=jpeg_quality)
    return transform.view(stored, view, where=where)


def train_transform(config) -> ImageTransform:
    """The training transform of ``config`` (``image_size``, ``preprocessing``, ``color_jitter``,
    ``channel_order``)."""
    return ImageTransform(int(config.image_size), config.preprocessing, float(config.color_jitter), train=True,
                          channel_order=config.channel_order)


def eval_transform(config) -> ImageTransform:
    """The evaluation transform of ``config``: centre crop or squash, no jitter."""
    return ImageTransform(int(config.image_size), config.preprocessing, 0.0, train=False,
                          channel_order=config.channel_order)
