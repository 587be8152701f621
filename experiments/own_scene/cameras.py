"""Which photos share a camera (``--camera_mode``) and a known calibration (``--intrinsics``).

The rule of ``--camera_mode=auto``: photos share a camera when they come from one device at one size and
focal length, read from EXIF (make, model, FocalLength or FocalLengthIn35mmFilm, and the upright size).
Photos without EXIF make and model (a video's frames, exported or edited photos) share a camera when they
lie in one folder and have one size. So a video's frames get one camera, the photos of one phone at one
zoom one camera, and internet photos (other devices, sizes or zooms) a camera each. ``single`` gives every
photo one camera (they must share a size), ``per_folder`` one per folder (and size), ``per_image`` one each.

``--intrinsics="fx fy cx cy"`` (pixels of the upright image, the centre of the top-left pixel at (0, 0)),
optionally followed by OpenCV's ``k1 k2 p1 p2``: one camera for every photo, held fixed while mapping.
"""

from __future__ import annotations

import dataclasses

from experiments.own_scene.inputs import Photo

CAMERA_MODES = ("auto", "single", "per_folder", "per_image")
CAMERA_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
PIXEL_CENTRE = 0.5  # COLMAP puts the centre of the top-left pixel at (0.5, 0.5); we put it at (0, 0)


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A known calibration: ``model`` (``PINHOLE`` or ``OPENCV``) and ``params`` in COLMAP's order and
    pixel convention (``fx fy cx cy [k1 k2 p1 p2]``, principal point + 0.5)."""

    model: str
    params: tuple[float, ...]

    @property
    def colmap_params(self) -> str:
        return ",".join(f"{v:.10g}" for v in self.params)


def parse_intrinsics(text: str | None) -> Intrinsics | None:
    """``"fx fy cx cy [k1 k2 p1 p2]"`` (our pixel convention) -> :class:`Intrinsics`, or None.

    Raises:
      ValueError: not 4 or 8 numbers, or a focal length that is not positive (names the flag).
    """
    if not text:
        return None
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        values = []
    if len(values) not in (4, 8) or not (values[0] > 0 and values[1] > 0):
        raise ValueError(f"--intrinsics={text!r}: expected 'fx fy cx cy' (pixels of the upright photo, fx, fy > 0), "
                         "optionally followed by OpenCV's 'k1 k2 p1 p2'")
    fx, fy, cx, cy, *distortion = values
    return Intrinsics("OPENCV" if distortion else "PINHOLE",
                      (fx, fy, cx + PIXEL_CENTRE, cy + PIXEL_CENTRE, *distortion))


def _key(photo: Photo, mode: str) -> tuple:
    if mode == "single":
        return ("all",)
    if mode == "per_image":
        return (photo.name,)
    if mode == "per_folder":
        return (photo.folder, photo.size)
    if photo.make or photo.model:
        return ("exif", photo.make, photo.model, photo.focal_mm or photo.focal_35mm, photo.size)
    return ("folder", photo.folder, photo.size)


def camera_groups(photos: list[Photo] | tuple[Photo, ...], mode: str = "auto",
                  intrinsics: Intrinsics | None = None) -> list[list[Photo]]:
    """The photos grouped by camera (see the module docstring), groups in order of their first photo.

    Raises:
      ValueError: an unknown mode; ``single`` or ``--intrinsics`` with photos of several sizes, or
        ``--intrinsics`` with ``per_folder`` / ``per_image`` (names the sizes and a way out).
    """
    if mode not in CAMERA_MODES:
        raise ValueError(f"--camera_mode={mode}: expected one of {CAMERA_MODES}")
    if intrinsics is not None:
        if mode not in ("auto", "single"):
            raise ValueError(f"--intrinsics gives every photo one camera: it cannot go with --camera_mode={mode}")
        mode = "single"
    groups: dict[tuple, list[Photo]] = {}
    for photo in photos:
        groups.setdefault(_key(photo, mode), []).append(photo)
    for members in groups.values():
        sizes = sorted({p.size for p in members})
        if len(sizes) > 1:
            why = "--intrinsics" if intrinsics is not None else f"--camera_mode={mode}"
            shown = ", ".join(f"{w}x{h}" for w, h in sizes[:5])
            raise ValueError(f"{why}: one camera for photos of {len(sizes)} sizes ({shown}, e.g. {members[0].name}): "
                             "use --camera_mode=auto, or resize the photos to one size")
    return list(groups.values())


def describe_group(members: list[Photo]) -> dict:
    """The report's words for a camera group: its first photo, count, size and EXIF device."""
    first = members[0]
    device = " ".join(v for v in (first.make, first.model) if v) or None
    return {"first_image": first.name, "images": len(members), "size": list(first.size), "device": device,
            "exif_focal_mm": first.focal_mm, "exif_focal_35mm": first.focal_35mm}
