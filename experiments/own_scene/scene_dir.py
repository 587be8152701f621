"""The scene directory ``reconstruct`` writes, and the rule that keeps a user's files safe.

A scene directory is ``reconstruct``'s own when it holds :data:`STATE_FILE` (written first, before any
other output) or, made before 2026-12-23, a ``reconstruction_report.json``. ``reconstruct`` writes only
the entries of :data:`OWN_ENTRIES`, and records in the state file which it wrote. Before any work,
:func:`claim` refuses an ``--out`` that is, or lies inside, the ``--images`` folder, and an ``--out``
holding anything it did not write, except the inputs: the ``--images`` folder (``--images=scene/images
--out=scene``, the common COLMAP layout) or the ``--video`` file, the split lists the ``colmap_scene``
builder reads (``test_list.txt``, ``test_sequences.txt``), prepared datasets (``tfds/``) and file
managers' files. Re-running into its own directory replaces only what it wrote itself, saying so first
(:func:`replace`); the features and matches of a run with the same photos and camera options are kept
and reused (resume).
"""

from __future__ import annotations

import json
import os
import shutil

from absl import logging

from datasets.colmap_scene import colmap_model
from experiments.own_scene import inputs as inputs_lib

STATE_FILE = "reconstruct_state.json"
WORK_DIR = "colmap"  # the feature database, the mapped pieces
LOG_FILE = "colmap.log"
MODEL_DIR = "sparse"  # the model kept (as COLMAP estimated it)
UNDISTORTED_DIR = "undistorted"  # pinhole images and model, for a camera model with distortion
VIDEO_DIR = "video_frames"
OWN_ENTRIES = (STATE_FILE, colmap_model.REPORT_FILE, WORK_DIR, LOG_FILE, MODEL_DIR, UNDISTORTED_DIR,
               VIDEO_DIR, inputs_lib.UPRIGHT_DIR)
LEGACY_ENTRIES = (colmap_model.REPORT_FILE, WORK_DIR, MODEL_DIR, VIDEO_DIR, colmap_model.IMAGES_DIR)  # before 2026-12-23
KEPT_ENTRIES = ("test_list.txt", "test_sequences.txt", "tfds")  # the builder's inputs and outputs: never touched


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _top_entry(path: str, scene: str) -> str | None:
    """The entry of ``scene`` that holds ``path`` (its first component below ``scene``), or None."""
    return os.path.relpath(path, scene).split(os.sep)[0] if _inside(path, scene) and path != scene else None


def read_state(scene_dir: str) -> dict | None:
    """The state file of ``scene_dir`` (``{"written", "arguments", "finished", ...}``), or None."""
    path = os.path.join(scene_dir, STATE_FILE)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def write_state(scene_dir: str, state: dict) -> None:
    os.makedirs(scene_dir, exist_ok=True)
    path = os.path.join(scene_dir, STATE_FILE)
    with open(path + ".tmp", "w") as f:
        json.dump(state, f, indent=2)
    os.replace(path + ".tmp", path)


def claim(out_dir: str, images_dir: str | None = None, video: str | None = None) -> dict:
    """Checks ``out_dir`` before any work (see the module docstring) and returns the state to continue
    with: ``{"written": [entries of ours present], "previous": the earlier state or None, "legacy": bool,
    "inputs": [entries that are inputs]}``.

    Raises:
      ValueError: ``--out`` is or lies inside ``--images``; ``--images`` lies inside an entry ``reconstruct``
        writes; ``--out`` is a file; or it holds entries ``reconstruct`` did not write (every one named).
    """
    out = os.path.realpath(out_dir)
    sources = [os.path.realpath(p) for p in (images_dir, video) if p]
    if images_dir and _inside(out, os.path.realpath(images_dir)):
        raise ValueError(f"--out={out_dir} is inside --images={images_dir}: reconstruct never writes into the photos' "
                         "folder; give a scene directory beside it (e.g. --images=scene/images --out=scene)")
    for source in sources:
        entry = _top_entry(source, out)
        if entry in OWN_ENTRIES:
            raise ValueError(f"{source} lies in {os.path.join(out_dir, entry)}, which reconstruct writes: move the "
                             "photos (or the video) out of it first")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out={out_dir} is a file, not a folder")
    present = sorted(os.listdir(out)) if os.path.isdir(out) else []
    previous = read_state(out) if os.path.isdir(out) else None
    legacy = previous is None and colmap_model.REPORT_FILE in present
    ours = set(OWN_ENTRIES if previous is not None else LEGACY_ENTRIES if legacy else ())
    if previous is not None:
        ours |= set(previous.get("legacy_kept", []))
    held = {e for e in (_top_entry(s, out) for s in sources) if e}
    foreign = [e for e in present if e not in ours and e not in held and e not in KEPT_ENTRIES
               and e.lower() not in inputs_lib.IGNORED_FILES]
    if foreign:
        shown = ", ".join(foreign[:10]) + (" ..." if len(foreign) > 10 else "")
        raise ValueError(f"--out={out_dir} holds {len(foreign)} entries reconstruct did not write ({shown}): it writes "
                         "only into a new folder or one it made itself; give another --out (nothing was changed)")
    written = [e for e in present if e in ours and e not in held]
    return {"written": written, "previous": previous, "legacy": legacy, "inputs": sorted(held)}


def replace(out_dir: str, entries: list[str], why: str) -> list[str]:
    """Removes ``entries`` of ``out_dir`` that an earlier ``reconstruct`` wrote (checked by :func:`claim`),
    logging each first; returns them. Anything not among :data:`OWN_ENTRIES` and
    :data:`LEGACY_ENTRIES` is refused."""
    removed = []
    for entry in entries:
        if entry not in OWN_ENTRIES + LEGACY_ENTRIES or entry in (STATE_FILE,):
            raise ValueError(f"reconstruct: {entry!r} is not an entry it writes; refusing to remove it")
        path = os.path.join(out_dir, entry)
        if not os.path.lexists(path):
            continue
        logging.info("reconstruct: replacing %s (%s)", path, why)
        print(f"replacing {path} ({why})")
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
        removed.append(entry)
    return removed
