"""datasets.sources.decode_image: photos of every common kind become the RGB picture a viewer shows."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from datasets import sources


def _encode(image: Image.Image, fmt: str = "PNG", **kwargs) -> bytes:
    out = io.BytesIO()
    image.save(out, format=fmt, **kwargs)
    return out.getvalue()


def _decoded(data: bytes) -> np.ndarray:
    image = sources.decode_image(data, where="test.png")
    assert image.mode == "RGB"
    return np.asarray(image)


def test_grayscale_becomes_three_equal_channels():
    gray = np.arange(48, dtype=np.uint8).reshape(6, 8) * 5
    rgb = _decoded(_encode(Image.fromarray(gray, "L")))
    assert rgb.shape == (6, 8, 3)
    for c in range(3):
        np.testing.assert_array_equal(rgb[..., c], gray)


def test_transparency_is_composited_over_white():
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[0, 0] = (200, 100, 50, 255)  # opaque: kept
    rgba[0, 1] = (200, 100, 50, 0)    # transparent: white
    rgba[1, 0] = (0, 0, 0, 128)       # half black over white: mid grey
    rgba[1, 1] = (10, 20, 30, 255)
    rgb = _decoded(_encode(Image.fromarray(rgba, "RGBA")))
    np.testing.assert_array_equal(rgb[0, 0], (200, 100, 50))
    np.testing.assert_array_equal(rgb[0, 1], (255, 255, 255))
    assert np.all(np.abs(rgb[1, 0].astype(int) - 127) <= 1)
    np.testing.assert_array_equal(rgb[1, 1], (10, 20, 30))


def test_palette_images_give_their_palette_colours():
    palette_image = Image.new("P", (3, 1))
    palette_image.putpalette([255, 0, 0, 0, 255, 0, 0, 0, 255] + [0] * (768 - 9))
    palette_image.putdata([0, 1, 2])
    rgb = _decoded(_encode(palette_image))
    np.testing.assert_array_equal(rgb[0], [(255, 0, 0), (0, 255, 0), (0, 0, 255)])


def test_sixteen_bit_pngs_are_scaled_not_clipped():
    values = np.array([[0, 257, 32896, 65535]], np.uint16)  # 0, 1, 128, 255 in 8 bits
    rgb = _decoded(_encode(Image.fromarray(values)))  # uint16 -> mode I;16
    np.testing.assert_array_equal(rgb[0, :, 0], [0, 1, 128, 255])
    np.testing.assert_array_equal(rgb[..., 0], rgb[..., 2])


def test_exif_rotated_jpegs_come_upright():
    pixels = np.zeros((20, 40, 3), np.uint8)
    pixels[:, :20] = 255  # left half white, as stored
    exif = Image.Exif()
    exif[0x0112] = 6  # orientation: the viewer turns the stored image 90 degrees clockwise
    rgb = _decoded(_encode(Image.fromarray(pixels), "JPEG", quality=95, exif=exif.tobytes()))
    assert rgb.shape == (40, 20, 3)  # portrait now
    assert rgb[:10].mean() > 200 and rgb[-10:].mean() < 50  # the white half is on top


def test_a_corrupt_file_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"photo.jpg: not a readable image"):
        sources.decode_image(b"\xff\xd8 not really a jpeg", where="photo.jpg")


def test_encode_frame_of_a_large_photo_stores_the_short_side_as_jpeg():
    photo = Image.fromarray(np.random.default_rng(0).integers(0, 256, (1080, 1920, 3), dtype=np.uint8))
    stored = sources.encode_frame(_encode(photo), where="x.png", short_side=256, jpeg_quality=95)
    image = Image.open(io.BytesIO(stored))
    assert image.format == "JPEG" and image.size == (455, 256)
