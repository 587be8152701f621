"""COLMAP through ``pycolmap``, in stages the terminal can follow and a killed run can resume.

- :func:`quiet_log`: COLMAP's own log (several hundred lines a run) goes to ``SCENE_DIR/colmap.log``.
- :func:`extract`: SIFT, a chunk of images at a time (a progress bar), one camera per group of
  ``experiments.own_scene.cameras``; images already in the database are not extracted again.
- :func:`match`: image pairs (``experiments.own_scene.pairs``) matched a chunk at a time; pairs already
  matched in the database are reused.
- :func:`map_images`: incremental mapping, a bar of the images registered.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import sys
import threading
import time

from tqdm import tqdm

from datasets.colmap_scene import colmap_model
from experiments.own_scene.cameras import Intrinsics
from experiments.own_scene.inputs import Photo

EXTRACTION_CHUNK = 8  # images a call of extract_features: the bar moves at least this often
MATCHING_CHUNK = 200  # image pairs a call of match_image_pairs
HEARTBEAT_SECONDS = 5.0  # the bar's elapsed time is redrawn this often while a chunk runs


@contextlib.contextmanager
def quiet_log(path: str, verbose: bool = False):
    """Sends what COLMAP writes to the process's standard error (file descriptor 2) to ``path``
    (appended) for the duration, unless ``verbose``. Python's own ``sys.stderr`` goes there too meanwhile;
    progress is written to standard output."""
    if verbose:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "ab") as log:
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


@contextlib.contextmanager
def stage_bar(description: str, total: int, unit: str):
    """A tqdm bar on standard output whose elapsed time is redrawn every :data:`HEARTBEAT_SECONDS` even
    while no item finishes (a long chunk, bundle adjustment)."""
    bar = tqdm(total=total, desc=description, unit=unit, file=sys.stdout, dynamic_ncols=True, mininterval=1.0)
    stop = threading.Event()

    def beat():
        while not stop.wait(HEARTBEAT_SECONDS):
            bar.refresh()

    ticker = threading.Thread(target=beat, daemon=True)
    ticker.start()
    try:
        yield bar
    finally:
        stop.set()
        ticker.join()
        bar.close()


def _chunks(items: list, size: int):
    for start in range(0, len(items), size):
        yield items[start:start + size]


def _database_images(database: str) -> dict[str, tuple[int, int]]:
    """``{name: (image_id, camera_id)}`` of the images with features in the database."""
    pycolmap = colmap_model.import_pycolmap()
    if not os.path.exists(database):
        return {}
    with pycolmap.Database.open(database) as db:
        return {im.name: (im.image_id, im.camera_id) for im in db.read_all_images()
                if db.exists_keypoints(im.image_id)}


def extract(database: str, root: str, groups: list[list[Photo]], names: dict[str, str], *, camera_model: str,
            intrinsics: Intrinsics | None, max_image_size: int, num_threads: int) -> dict:
    """SIFT features of every photo of ``groups`` (model names ``names[photo.name]``, files under
    ``root``), one camera per group; returns ``{"extracted", "reused", "seconds"}``."""
    pycolmap = colmap_model.import_pycolmap()
    t0 = time.perf_counter()
    done = _database_images(database)
    total = sum(len(g) for g in groups)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = int(max_image_size)
    extraction.num_threads = int(num_threads)
    reused = sum(names[p.name] in done for g in groups for p in g)
    with stage_bar("extracting features", total, "image") as bar:
        bar.update(reused)
        for members in groups:
            wanted = [names[p.name] for p in members]
            camera = next((done[n][1] for n in wanted if n in done), None)
            for chunk in _chunks([n for n in wanted if n not in done], EXTRACTION_CHUNK):
                reader = pycolmap.ImageReaderOptions()
                reader.camera_model = intrinsics.model if intrinsics else camera_model
                if intrinsics:
                    reader.camera_params = intrinsics.colmap_params
                if camera is not None:
                    reader.existing_camera_id = int(camera)
                pycolmap.extract_features(database, root, image_names=chunk, camera_mode=pycolmap.CameraMode.SINGLE,
                                          reader_options=reader, extraction_options=extraction,
                                          device=pycolmap.Device.cpu)
                done = _database_images(database)
                camera = done[chunk[0]][1] if chunk[0] in done else camera
                bar.update(len(chunk))
    missing = [n for g in groups for n in (names[p.name] for p in g) if n not in done]
    if missing:
        raise ValueError(f"COLMAP extracted no features from {len(missing)} images (e.g. {missing[0]}): see its log")
    return {"extracted": total - reused, "reused": reused, "seconds": time.perf_counter() - t0}


def _matched(database: str) -> set[tuple[str, str]]:
    """The image pairs (names, sorted) the database holds matches for (read with sqlite3: COLMAP's schema
    has a ``matches`` table keyed by ``pair_id``)."""
    pycolmap = colmap_model.import_pycolmap()
    if not os.path.exists(database):
        return set()
    with contextlib.closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True)) as db:
        ids = dict(db.execute("SELECT image_id, name FROM images"))
        pair_ids = [row[0] for row in db.execute("SELECT pair_id FROM matches")]
    pairs = set()
    for pair_id in pair_ids:
        a, b = pycolmap.pair_id_to_image_pair(int(pair_id))
        if a in ids and b in ids:
            pairs.add(tuple(sorted((ids[a], ids[b]))))
    return pairs


def match(database: str, pairs: list[tuple[str, str]], work_dir: str, num_threads: int, description: str) -> dict:
    """Matches and verifies ``pairs`` (image names) a chunk at a time; pairs the database already holds are
    reused. Returns ``{"pairs", "matched", "reused", "seconds"}``."""
    pycolmap = colmap_model.import_pycolmap()
    t0 = time.perf_counter()
    done = _matched(database)
    todo = [p for p in pairs if tuple(sorted(p)) not in done]
    options = pycolmap.FeatureMatchingOptions()
    options.num_threads = int(num_threads)
    pair_file = os.path.join(work_dir, "pairs.txt")
    with stage_bar(description, len(pairs), "pair") as bar:
        bar.update(len(pairs) - len(todo))
        for chunk in _chunks(todo, MATCHING_CHUNK):
            with open(pair_file, "w") as f:
                f.writelines(f"{a} {b}\n" for a, b in chunk)
            pycolmap.match_image_pairs(database, matching_options=options,
                                       pairing_options=pycolmap.ImportedPairingOptions(match_list_path=pair_file),
                                       device=pycolmap.Device.cpu)
            bar.update(len(chunk))
    if os.path.exists(pair_file):
        os.remove(pair_file)
    return {"pairs": len(pairs), "matched": len(todo), "reused": len(pairs) - len(todo),
            "seconds": time.perf_counter() - t0}


def map_images(database: str, root: str, output: str, options, total: int, description: str = "registering images"):
    """Incremental mapping into ``output``: ``({index: Reconstruction}, seconds)``, a bar of registrations."""
    pycolmap = colmap_model.import_pycolmap()
    t0 = time.perf_counter()
    os.makedirs(output, exist_ok=True)
    with stage_bar(description, total, "image") as bar:
        def registered():
            if bar.n < bar.total:
                bar.update(1)

        pieces = pycolmap.incremental_mapping(database, root, output, options=options,
                                              initial_image_pair_callback=lambda: bar.update(min(2, bar.total - bar.n)),
                                              next_image_callback=registered)
    return dict(pieces), time.perf_counter() - t0
