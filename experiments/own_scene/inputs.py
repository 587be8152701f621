"""A user's photos as ``experiments.reconstruct`` reads them, every file checked before COLMAP starts.

:func:`scan` walks ``--images`` (sub-folders are sequences) and decodes every image file completely (a
truncated JPEG, which ``PIL.Image.verify`` passes, fails here), reading what the camera rule and the EXIF
rule need: the upright size, the EXIF orientation tag, make, model and focal length. Files with other
extensions are listed, not used; OS metadata files (``.DS_Store``, ``Thumbs.db``) are passed over.
HEIC/HEIF (the iPhone default) is read with ``pillow-heif`` (installed with ``.[colmap]``), which returns
the picture upright.

:func:`stage` makes the folder COLMAP reads: ``--images`` itself when every photo is upright JPEG/PNG/...,
else ``SCENE_DIR/upright/`` with every photo: those with an EXIF rotation written upright (the rotation
applied once, the tag dropped, the rest of EXIF kept), HEIC as JPEG (``NAME.heic.jpg``), the others
copied byte for byte. COLMAP, the ``colmap_scene`` builder, ``evaluate`` and ``localize`` then all see the
same pixels. The user's files are only read.
"""

from __future__ import annotations

import dataclasses
import os
import shutil

from PIL import Image, ImageOps

from datasets import labels as labels_lib

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
HEIF_EXTENSIONS = (".heic", ".heif")
IGNORED_FILES = (".ds_store", "thumbs.db", "desktop.ini")  # written by file managers, never photos
UPRIGHT_DIR = "upright"
JPEG_QUALITY = 95  # of the upright copies of rotated JPEGs and of converted HEIC photos
ORIENTATION_TAG, MAKE_TAG, MODEL_TAG = 0x0112, 0x010F, 0x0110
EXIF_IFD, FOCAL_TAG, FOCAL_35MM_TAG = 0x8769, 0x920A, 0xA405


@dataclasses.dataclass(frozen=True)
class Photo:
    """One readable photo: ``name`` relative to ``--images`` (``/``-separated); ``size`` ``(W, H)`` upright
    (after EXIF); ``orientation`` the EXIF tag (1 = stored upright; 2-8 = the viewer turns or mirrors it);
    ``make``, ``model``, ``focal_mm`` (EXIF FocalLength) and ``focal_35mm`` (FocalLengthIn35mmFilm), None
    when absent; ``heif`` for HEIC/HEIF files."""

    name: str
    size: tuple[int, int]
    orientation: int = 1
    make: str | None = None
    model: str | None = None
    focal_mm: float | None = None
    focal_35mm: float | None = None
    heif: bool = False

    @property
    def folder(self) -> str:
        return os.path.dirname(self.name)

    @property
    def rotated(self) -> bool:
        return self.orientation not in (0, 1)


@dataclasses.dataclass(frozen=True)
class Inputs:
    """What :func:`scan` found: the ``photos`` used (natural order), ``unreadable`` ``[(name, reason)]``
    (skipped with ``skip_unreadable``) and ``other_files`` (other extensions, not used)."""

    images_dir: str
    photos: tuple[Photo, ...]
    unreadable: tuple[tuple[str, str], ...] = ()
    other_files: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.photos]


def register_heif() -> bool:
    """Lets PIL open HEIC/HEIF files when ``pillow-heif`` is installed; returns whether it is."""
    try:
        import pillow_heif
    except ImportError:
        return False
    pillow_heif.register_heif_opener()
    return True


def _text(value) -> str | None:
    text = str(value).strip("\x00 ").strip() if value is not None else ""
    return text or None


def _number(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if number > 0 else None


def read_photo(path: str, name: str) -> Photo:
    """Decodes the whole file and reads its EXIF (see :class:`Photo`).

    Raises:
      ValueError: the file is not a readable image (names it and PIL's reason).
    """
    heif = name.lower().endswith(HEIF_EXTENSIONS)
    try:
        with Image.open(path) as image:
            image.load()  # the whole picture: a truncated file raises here
            exif = image.getexif()
            orientation = int(exif.get(ORIENTATION_TAG, 1) or 1)
            upright = ImageOps.exif_transpose(image) if orientation not in (0, 1) else image
            size = (int(upright.width), int(upright.height))
            details = exif.get_ifd(EXIF_IFD)
    except Exception as err:  # PIL raises several types for corrupt or truncated files
        raise ValueError(f"{path}: not a readable image ({type(err).__name__}: {err})") from None
    return Photo(name=name, size=size, orientation=orientation, make=_text(exif.get(MAKE_TAG)),
                 model=_text(exif.get(MODEL_TAG)), focal_mm=_number(details.get(FOCAL_TAG)),
                 focal_35mm=_number(details.get(FOCAL_35MM_TAG)), heif=heif)


def list_files(images_dir: str) -> tuple[list[str], list[str]]:
    """``(image names, other names)`` under ``images_dir`` (recursively, ``/``-separated, natural order);
    hidden files and :data:`IGNORED_FILES` are left out.

    Raises:
      ValueError: the folder does not exist.
    """
    if not os.path.isdir(images_dir):
        raise ValueError(f"--images={images_dir}: not a folder")
    images, others = [], []
    for root, dirs, files in os.walk(images_dir):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in files:
            if name.startswith(".") or name.lower() in IGNORED_FILES:
                continue
            relative = os.path.relpath(os.path.join(root, name), images_dir).replace(os.sep, "/")
            (images if name.lower().endswith(IMAGE_EXTENSIONS + HEIF_EXTENSIONS) else others).append(relative)
    return sorted(images, key=labels_lib.natural_key), sorted(others, key=labels_lib.natural_key)


def scan(images_dir: str, *, skip_unreadable: bool = False, min_images: int = 1, progress=None) -> Inputs:
    """Every image of ``images_dir`` decoded and described (see the module docstring).

    Args:
      skip_unreadable: leave unreadable files out (listed in :attr:`Inputs.unreadable`) instead of
        refusing the folder.
      min_images: fewer readable photos are refused.
      progress: called with the number of files checked so far (for a progress bar).

    Raises:
      ValueError: unreadable files (every one named, unless ``skip_unreadable``), HEIC files without
        ``pillow-heif``, or fewer than ``min_images`` readable photos.
    """
    names, others = list_files(images_dir)
    heif = [n for n in names if n.lower().endswith(HEIF_EXTENSIONS)]
    if heif and not register_heif():
        raise ValueError(f"--images={images_dir}: {len(heif)} HEIC/HEIF photos (e.g. {heif[0]}) need pillow-heif: "
                         "pip install -e '.[colmap]' (or convert them to JPEG)")
    photos, unreadable = [], []
    for i, name in enumerate(names):
        try:
            photos.append(read_photo(os.path.join(images_dir, name), name))
        except ValueError as err:  # "<path>: not a readable image (<PIL's reason>)" -> "<PIL's reason>"
            unreadable.append((name, str(err).split(": not a readable image (", 1)[-1].removesuffix(")")))
        if progress is not None:
            progress(i + 1)
    if unreadable and not skip_unreadable:
        listed = "; ".join(f"{n} ({why})" for n, why in unreadable[:10]) + (" ..." if len(unreadable) > 10 else "")
        raise ValueError(f"--images={images_dir}: {len(unreadable)} files are not readable images: {listed} "
                         "(remove them, or pass --skip_unreadable to leave them out)")
    if len(photos) < min_images:
        raise ValueError(f"--images={images_dir}: {len(photos)} readable images ({', '.join(IMAGE_EXTENSIONS + HEIF_EXTENSIONS)}), "
                         f"at least {min_images} are needed for a reconstruction (photograph the place from many "
                         "overlapping viewpoints)")
    return Inputs(images_dir, tuple(photos), tuple(unreadable), tuple(others))


def staged_name(photo: Photo) -> str:
    """The name COLMAP and the model use for a photo: its own, ``NAME.jpg`` for HEIC/HEIF, white space
    replaced by ``_`` (COLMAP's pair lists are separated by spaces)."""
    name = "".join("_" if c.isspace() else c for c in photo.name)
    return f"{name}.jpg" if photo.heif else name


def needs_staging(inputs: Inputs) -> bool:
    """Whether COLMAP cannot read ``--images`` as it is: a photo with an EXIF rotation, a HEIC one, or a
    name with white space."""
    return any(p.rotated or p.heif or staged_name(p) != p.name for p in inputs.photos)


def _write_upright(source: str, target: str, photo: Photo) -> None:
    with Image.open(source) as image:
        exif = image.getexif()
        upright = ImageOps.exif_transpose(image)
        exif.pop(ORIENTATION_TAG, None)  # applied: the tag is dropped
        upright = upright.convert("RGB") if upright.mode not in ("RGB", "L") else upright
        tmp = target + ".tmp"
        fmt = "JPEG" if photo.heif or source.lower().endswith((".jpg", ".jpeg")) else None
        upright.save(tmp, format=fmt or image.format, exif=exif.tobytes(),
                     **({"quality": JPEG_QUALITY} if (fmt or image.format) == "JPEG" else {}))
    os.replace(tmp, target)


def stage(inputs: Inputs, scene_dir: str) -> tuple[str, dict[str, str], dict]:
    """The folder COLMAP reads and each photo's model name (see the module docstring).

    Returns ``(root, {photo name: model name}, summary)``; ``summary``: ``{"folder", "rotated",
    "orientations" {tag: count}, "heif", "copied", "written"}`` (``copied``, ``written``: files made by
    this call). Upright copies already in ``SCENE_DIR/upright`` (a
    resumed run, same photos) are kept.
    """
    names = {p.name: staged_name(p) for p in inputs.photos}
    clashes = len(names) - len(set(names.values()))
    if clashes:
        raise ValueError(f"--images={inputs.images_dir}: {clashes} photos would share a name once white space is "
                         "replaced by '_' (or a HEIC photo gets '.jpg'): rename them")
    orientations: dict[int, int] = {}
    for p in inputs.photos:
        if p.rotated:
            orientations[p.orientation] = orientations.get(p.orientation, 0) + 1
    summary = {"folder": None, "rotated": sum(orientations.values()), "orientations": orientations,
               "heif": sum(p.heif for p in inputs.photos), "copied": 0, "written": 0}
    if not needs_staging(inputs):
        return inputs.images_dir, names, summary
    root = os.path.join(scene_dir, UPRIGHT_DIR)
    for photo in inputs.photos:
        source, target = os.path.join(inputs.images_dir, photo.name), os.path.join(root, names[photo.name])
        if os.path.exists(target):
            continue
        os.makedirs(os.path.dirname(target), exist_ok=True)
        if photo.rotated or photo.heif:
            _write_upright(source, target, photo)
            summary["written"] += 1
        else:
            shutil.copyfile(source, target)
            summary["copied"] += 1
    summary["folder"] = UPRIGHT_DIR
    return root, names, summary
