"""datasets.transforms: Inception crops, the notebook's squash, colour jitter."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from configs import default
from datasets import transforms
from experiments.core import config_check


def _stored_jpeg(size=(455, 256)) -> bytes:
    rng = np.random.default_rng(0)
    pixels = (rng.uniform(0.2, 0.7, (size[1], size[0], 3)) * 255).astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="JPEG", quality=95)
    return out.getvalue()


def test_inception_preprocessing_crops_224_and_maps_to_minus_one_one():
    jpeg = _stored_jpeg()
    decoded = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), np.float32)
    centre = transforms.ImageTransform(224, "inception", 0.0, train=False)(jpeg, None)
    assert centre.shape == (224, 224, 3) and centre.dtype == np.float32
    np.testing.assert_allclose(centre, decoded[16:240, 115:339] / 127.5 - 1.0, atol=1e-6)
    crops = [transforms.ImageTransform(224, "inception", 0.0, train=True)(jpeg, np.random.default_rng(s))
             for s in range(3)]
    assert not np.array_equal(crops[0], crops[1])
    scaled = decoded / 127.5 - 1.0
    for crop in crops:  # every random crop is a 224 window of the decoded image
        corner = np.all(np.abs(scaled[:33, :232] - crop[0, 0]) < 1e-6, axis=-1)
        assert any(np.allclose(crop, scaled[t : t + 224, l : l + 224], atol=1e-6) for t, l in np.argwhere(corner))


def test_paper_preprocessing_squashes_and_min_max_normalises():
    jpeg = _stored_jpeg()
    image = transforms.ImageTransform(224, "paper", 0.0, train=False)(jpeg, None)
    assert image.shape == (224, 224, 3)
    assert image.min() == 0.0 and image.max() == pytest.approx(1.0)
    squashed = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB").resize((224, 224), Image.Resampling.BILINEAR))
    squashed = squashed.astype(np.float32)
    np.testing.assert_allclose(image, (squashed - squashed.min()) / (squashed.max() - squashed.min()), atol=1e-6)


def test_color_jitter_is_random_but_seeded_and_training_only():
    jpeg = _stored_jpeg()
    jitter = transforms.ImageTransform(64, "inception", 0.4, train=True)
    plain = transforms.ImageTransform(64, "inception", 0.0, train=True)
    a, b = jitter(jpeg, np.random.default_rng(1)), jitter(jpeg, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, plain(jpeg, np.random.default_rng(1)))
    assert -1.0 <= a.min() and a.max() <= 1.0
    evaluation = transforms.ImageTransform(64, "inception", 0.4, train=False)
    np.testing.assert_array_equal(evaluation(jpeg, None), transforms.ImageTransform(64, "inception", 0.0, False)(jpeg, None))


def test_only_crop_free_jitter_free_training_transforms_are_deterministic():
    assert transforms.ImageTransform(64, "paper", 0.0, train=True).deterministic
    assert not transforms.ImageTransform(64, "paper", 0.1, train=True).deterministic
    assert not transforms.ImageTransform(64, "inception", 0.0, train=True).deterministic
    assert transforms.ImageTransform(64, "inception", 0.3, train=False).deterministic


def test_a_crop_larger_than_the_image_names_the_frame():
    with pytest.raises(ValueError, match=r"seq1/frame00001.png: image 455x256 is smaller than the 300x300 crop"):
        transforms.ImageTransform(300, "inception", 0.0, train=False)(_stored_jpeg(), None, where="seq1/frame00001.png")


@pytest.mark.parametrize("field, value, message", [
    ("preprocessing", "imagenet", r"config.preprocessing = 'imagenet': expected one of \('inception', 'paper'\)"),
    ("color_jitter", 1.0, r"config.color_jitter = 1.0: expected a finite number >= 0 and < 1"),
    ("channel_order", "gbr", r"config.channel_order = 'gbr': expected one of \('rgb', 'bgr'\)"),
])
def test_bad_transform_settings_are_refused_by_the_config_check(field, value, message):
    config = default.get_config()
    config[field] = value
    with pytest.raises(ValueError, match=message):
        config_check.check(config)


def test_test_time_views_are_the_documented_crops():
    jpeg = _stored_jpeg()
    decoded = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), np.float32)
    inception = transforms.ImageTransform(224, "inception", 0.0, train=False)
    np.testing.assert_array_equal(inception.view(jpeg, 0), inception(jpeg, None))
    # view 1 sits at (0.25, 0.25) of the crop range: 455 - 224 = 231 -> left 58, 256 - 224 = 32 -> top 8
    np.testing.assert_allclose(inception.view(jpeg, 1), decoded[8:232, 58:282] / 127.5 - 1.0, atol=1e-6)
    paper = transforms.ImageTransform(64, "paper", 0.0, train=False)
    # view 6 squashes the 92 % box (419x236) at (0.5, 0.75) of its range: left 0.5 * 36 = 18, top 0.75 * 20 = 15
    box = Image.open(io.BytesIO(jpeg)).convert("RGB").crop((18, 15, 18 + 419, 15 + 236))
    squashed = np.asarray(box.resize((64, 64), Image.Resampling.BILINEAR), np.float32)
    expected = (squashed - squashed.min()) / (squashed.max() - squashed.min())
    np.testing.assert_allclose(paper.view(jpeg, 6), expected, atol=1e-6)
    assert len({paper.view(jpeg, v).tobytes() for v in range(len(transforms.VIEW_POSITIONS))}) == 9


def test_views_are_refused_for_training_transforms_and_unknown_indices():
    jpeg = _stored_jpeg()
    with pytest.raises(ValueError, match=r"views of an evaluation transform"):
        transforms.ImageTransform(64, "paper", 0.0, train=True).view(jpeg, 1)
    with pytest.raises(ValueError, match=r"view index must be in \[0, 9\), got 9"):
        transforms.ImageTransform(64, "paper", 0.0, train=False).view(jpeg, 9)
