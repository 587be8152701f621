"""Reading scene files from an extracted folder or straight from a zip (also a zip inside a zip).

The official archives are large (7-Scenes: a scene zip holding one zip per sequence), so nothing is
extracted to disk: a :class:`Tree` gives read access to files by their path relative to a scene root,
whether that root is a folder or a folder inside a zip. Every path in messages is shown as
``<archive or folder>:<relative path>`` so an error says exactly which file is missing or wrong.

Also here: :func:`encode_frame`, the prepare-time image conversion shared by the builders (decode,
resize so that the shorter side is ``short_side`` pixels keeping the aspect ratio, JPEG-encode).
"""

from __future__ import annotations

import io
import zipfile
from typing import Iterable, Iterator

from etils import epath
import numpy as np
from PIL import Image, ImageOps


class Tree:
    """Read-only view of a folder tree; paths are ``/``-separated and relative to the tree root."""

    label: str

    def exists(self, path: str) -> bool:
        """Whether ``path`` is a file in the tree."""
        raise NotImplementedError

    def is_dir(self, path: str) -> bool:
        """Whether ``path`` is a folder in the tree."""
        raise NotImplementedError

    def read_bytes(self, path: str) -> bytes:
        """The content of file ``path``."""
        raise NotImplementedError

    def list_files(self, folder: str) -> list[str]:
        """Paths (relative to the tree root) of the files directly inside ``folder``, sorted."""
        raise NotImplementedError

    def read_many(self, paths: Iterable[str]) -> Iterator[tuple[str, bytes]]:
        """``(path, content)`` for each path, in the order that reads the storage sequentially."""
        for path in paths:
            yield path, self.read_bytes(path)

    def subtree(self, folder: str) -> "Tree":
        """The tree rooted at ``folder``."""
        raise NotImplementedError

    def open_zip(self, path: str) -> "ZipTree":
        """The zip file ``path`` of this tree, as a tree rooted at the zip's top level."""
        raise NotImplementedError

    def describe(self, path: str = "") -> str:
        """Human-readable location of ``path`` for messages."""
        return f"{self.label}:{path}" if path else self.label

    def close(self) -> None:
        """Releases open files (no-op for folders)."""


class DirTree(Tree):
    """A tree backed by a folder (any ``epath``-supported filesystem)."""

    def __init__(self, root: epath.PathLike):
        self.root = epath.Path(root)
        self.label = str(self.root)

    def exists(self, path: str) -> bool:
        return (self.root / path).is_file()

    def is_dir(self, path: str) -> bool:
        return (self.root / path).is_dir()

    def read_bytes(self, path: str) -> bytes:
        return (self.root / path).read_bytes()

    def list_files(self, folder: str) -> list[str]:
        base = self.root / folder
        prefix = f"{folder.rstrip('/')}/" if folder else ""
        return sorted(prefix + p.name for p in base.iterdir() if p.is_file())

    def subtree(self, folder: str) -> "DirTree":
        return DirTree(self.root / folder)

    def open_zip(self, path: str) -> "ZipTree":
        handle = (self.root / path).open("rb")
        return ZipTree(zipfile.ZipFile(handle), prefix="", label=str(self.root / path), handles=[handle])

    def describe(self, path: str = "") -> str:
        return str(self.root / path) if path else self.label


class ZipTree(Tree):
    """A tree backed by a folder inside an open zip file.

    Args:
      archive: the open ``zipfile.ZipFile``.
      prefix: folder inside the zip that is the tree root (``""`` or ends with ``/``).
      label: name of the zip for messages.
      handles: file objects to close with the tree.
    """

    def __init__(self, archive: zipfile.ZipFile, *, prefix: str, label: str, handles: list | None = None):
        self.archive = archive
        self.prefix = prefix
        self.label = label
        self._handles = list(handles or [])
        self._infos = {info.filename: info for info in archive.infolist() if not info.is_dir()}
        folders = set()
        for info in archive.infolist():
            parts = info.filename.rstrip("/").split("/")
            for end in range(1, len(parts) if not info.is_dir() else len(parts) + 1):
                folders.add("/".join(parts[:end]) + "/")
        self._folders = folders

    def _full(self, path: str) -> str:
        return self.prefix + path

    def exists(self, path: str) -> bool:
        return self._full(path) in self._infos

    def is_dir(self, path: str) -> bool:
        return self._full(path.rstrip("/")) + "/" in self._folders

    def read_bytes(self, path: str) -> bytes:
        return self.archive.read(self._infos[self._full(path)])

    def list_files(self, folder: str) -> list[str]:
        base = self._full(f"{folder.rstrip('/')}/" if folder else "")
        names = [n for n in self._infos if n.startswith(base) and "/" not in n[len(base):]]
        return sorted(n[len(self.prefix):] for n in names)

    def read_many(self, paths: Iterable[str]) -> Iterator[tuple[str, bytes]]:
        # In offset order: when the zip is itself inside a zip, its file object only seeks forward cheaply.
        ordered = sorted(paths, key=lambda p: self._infos[self._full(p)].header_offset)
        for path in ordered:
            yield path, self.read_bytes(path)

    def subtree(self, folder: str) -> "ZipTree":
        tree = ZipTree.__new__(ZipTree)
        tree.__dict__.update(self.__dict__)
        tree.prefix = self._full(f"{folder.rstrip('/')}/" if folder else "")
        tree._handles = []  # the parent owns the handles
        return tree

    def open_zip(self, path: str) -> "ZipTree":
        handle = self.archive.open(self._infos[self._full(path)])
        return ZipTree(zipfile.ZipFile(handle), prefix="", label=f"{self.label}:{self._full(path)}", handles=[handle])

    def describe(self, path: str = "") -> str:
        return f"{self.label}:{self._full(path)}" if (path or self.prefix) else self.label

    def top_level(self) -> list[str]:
        """Names of the folders and files at the top of the zip."""
        return sorted({name.split("/")[0] for name in self._folders | set(self._infos) if name.split("/")[0]})

    def close(self) -> None:
        self.archive.close()
        for handle in self._handles:
            handle.close()


def open_zip_file(path: epath.PathLike) -> ZipTree:
    """Opens the zip at ``path`` (a local or ``epath`` path) as a :class:`ZipTree` of its whole content."""
    return DirTree(epath.Path(path).parent).open_zip(epath.Path(path).name)


def resized_size(width: int, height: int, short_side: int) -> tuple[int, int]:
    """``(width, height)`` scaled so the shorter side is ``short_side`` pixels, aspect kept (rounded)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if width <= height:
        return short_side, max(short_side, round(height * short_side / width))
    return max(short_side, round(width * short_side / height)), short_side


def decode_image(data: bytes, *, where: str) -> Image.Image:
    """An image file as the RGB picture a viewer shows: ``(W, H)`` PIL image, mode ``"RGB"``, 8 bits.

    EXIF orientation is applied (a phone photo comes upright); 16-bit images (``I;16``, ``I``) are scaled
    to 8 bits by their full range (65535 -> 255), not clipped; grayscale, palette and CMYK images become
    RGB; transparency (RGBA, LA, palette with transparency) is composited over white.

    Raises:
      ValueError: naming ``where``, when the bytes are not a readable image.
    """
    try:
        image = Image.open(io.BytesIO(data))
        image.load()
        image = ImageOps.exif_transpose(image)
    except Exception as err:  # PIL raises several types for corrupt files.
        raise ValueError(f"{where}: not a readable image ({type(err).__name__}: {err})") from None
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        image = Image.fromarray((np.asarray(image, np.float64) / 257.0).round().clip(0, 255).astype(np.uint8))
    if image.mode == "P":
        image = image.convert("RGBA" if "transparency" in image.info else "RGB")
    if image.mode in ("RGBA", "LA", "PA"):
        rgba = image.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        image = Image.alpha_composite(white, rgba)
    return image.convert("RGB")


def encode_frame(data: bytes, *, where: str, short_side: int, jpeg_quality: int) -> bytes:
    """Decodes an image file (:func:`decode_image`), resizes it so its shorter side is ``short_side`` px,
    returns JPEG bytes: what the builders store for a frame, and what ``experiments.inference.localizer`` makes of
    a user's photo before the evaluation transform.

    Args:
      data: the encoded image (PNG, JPEG...).
      where: location used in the error message.
      short_side: target length of the shorter side, pixels (256: PoseNet's resize before 224 crops).
      jpeg_quality: JPEG quality, 1-95.

    Returns:
      Baseline JPEG of an RGB ``(H, W, 3)`` uint8 image with ``min(H, W) == short_side``.

    Raises:
      ValueError: the bytes are not a readable image.
    """
    image = decode_image(data, where=where)
    size = resized_size(image.width, image.height, short_side)
    if size != (image.width, image.height):
        image = image.resize(size, Image.Resampling.BICUBIC)
    out = io.BytesIO()
    image.save(out, format="JPEG", quality=jpeg_quality)
    return out.getvalue()


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of a ``(H, W, 3)`` uint8 array (used to make dummy data and test images)."""
    out = io.BytesIO()
    Image.fromarray(np.asarray(image, np.uint8)).save(out, format="PNG")
    return out.getvalue()
