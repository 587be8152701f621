"""``synthetic_scene``: camera poses and images rendered from a procedural 3D scene; nothing to download.

Five configs:

- ``courtyard``: outdoor, a 40 x 30 m square ringed by distinct buildings (King's College-like scale),
  455 x 256 frames (16:9), 60 degree horizontal field of view.
- ``room``: indoor, a 6.4 x 5.6 m furnished room (7-Scenes-like scale), 341 x 256 frames (4:3), 57.5 degrees.
- ``courtyard_unlike``: ``courtyard``'s scene, camera and training split (the same walks, so the same frames
  and poses: a model trained on ``courtyard`` can be tested on it), with a test split of walks unlike the
  training walks (``trajectories.COURTYARD_UNLIKE_TEST``): the square's diagonals, crossing the training
  lanes, at eye heights 1.1 m and 2.5 m (training 1.62-1.76 m), two of the four looking sideways.
- ``courtyard_many_walks``: ``courtyard``'s scene, training and validation splits, with a test split of
  twelve new walks like its test walks (``trajectories.COURTYARD_MANY_TEST``: its three test lanes, each
  walked four times, twice each way, 1400 frames), for measuring a calibration's coverage on more walks.
- ``courtyard_small``: every 6th frame of ``courtyard``'s walks (the same pixels and poses; 250 training,
  59 test and 120 validation frames): quick to render, for tests, the refinement benchmark's ``--quick``
  form and a first try.

Each split is a set of walking sequences (``train_00``, ...; ``test_00``, ...) on separate lanes (the
``courtyard_unlike`` test split: polyline walks; ``courtyard_many_walks``'s: more lane walks; both
``config.test_walks``), see ``trajectories``. The courtyard
configs (1.5.0) have a third split, ``validation`` (``validation_00``, ...), walks made like the test walks
on other lanes between the training lanes (``config.validation_mode = "split"`` uses it); the room has none.
Features are ``datasets.features.pose_features()``: ``position`` is the camera centre in the world frame
(metres, z up), ``orientation`` the camera-to-world unit quaternion ``(w, x, y, z)`` with ``w >= 0`` for an
OpenCV camera frame (looks along +z, x right, y down); ``points`` are surface points the frame's pixels see (1.4.0,
:func:`surface_points`), ``intrinsics`` the config's pinhole. The conventions, the trajectory parameters
(and ``test_walks`` where set), the per-sequence frame counts, the smallest train/test camera distance and
the scene's emblem landmarks (known 3D points) are in ``info.metadata``. Deterministic: the same version gives
the same poses and byte-identical record files on a given machine and jax version (:class:`Builder`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging

import numpy as np
import tensorflow_datasets as tfds
from tensorflow_datasets.core import example_serializer

from datasets import features as features_lib
from datasets import points as points_lib
from datasets.features import pose_features
from datasets.synthetic_scene import camera, materials, renderer, scenes, trajectories

log = logging.getLogger(__name__)

_CAMERA_CONVENTION = (
    "OpenCV camera frame: looks along +z, x right, y down. Pixel (u, v) = (column, row), the centre of the "
    "top-left pixel is (0, 0); a camera point (x, y, z) projects to (fx x / z + cx, fy y / z + cy). "
    "position = camera centre in world metres; orientation = camera-to-world rotation as a unit "
    "quaternion (w, x, y, z), w >= 0; a world point X has camera coordinates R^T (X - position)."
)
_WORLD_FRAME = "right-handed, metres, z up, ground/floor at z = 0; courtyard: +x east, +y north"


@dataclasses.dataclass(eq=False)
class SyntheticSceneConfig(tfds.core.BuilderConfig):
    """One synthetic scene and how it is filmed.

    Attributes:
      scene: key of ``scenes.SCENES``.
      width, height: image size in pixels (the shorter side is the dataset's 256).
      hfov_deg: horizontal field of view (degrees); square pixels, centred principal point.
      trajectory: the walks (``trajectories.TrajectoryConfig``).
      test_walks: if set, the test split is these polyline or lane walks instead of the trajectory's test
        lanes (``trajectories.make_sequences``); the training and validation splits are the trajectory's
        either way.
      frame_stride: keep every ``frame_stride``-th frame of each walk (1 = all). Frame numbers, poses and
        pixels of the kept frames are those of the full build, so a strided build is a subset of it
        (used by the tests for speed).
      min_train_test_distance: build fails if a test camera comes closer than this to a train camera (m).
      min_train_validation_distance: the same for the validation split's cameras, where there is one (m).
      clearance: build fails if a camera comes closer than this to a box or the enclosure walls (m).
      render_batch: frames per renderer call; render_threads: renderer calls in flight at once.
    """

    scene: str = "courtyard"
    width: int = 455
    height: int = 256
    hfov_deg: float = 60.0
    trajectory: trajectories.TrajectoryConfig | None = None
    test_walks: trajectories.PolylineWalks | trajectories.LaneWalks | None = None
    frame_stride: int = 1
    min_train_test_distance: float = 0.4
    min_train_validation_distance: float = 0.1
    clearance: float = 0.3
    render_batch: int = 4
    render_threads: int = 2

    @property
    def intrinsics(self) -> camera.Intrinsics:
        return camera.Intrinsics.from_horizontal_fov(self.width, self.height, self.hfov_deg)


COURTYARD = SyntheticSceneConfig(
    name="courtyard",
    description="Outdoor square, 40 x 30 m, nine buildings with distinct facades, tower, monument, trees; 455x256.",
    scene="courtyard", width=455, height=256, hfov_deg=60.0, trajectory=trajectories.COURTYARD,
    min_train_test_distance=0.1, clearance=1.0,
)
ROOM = SyntheticSceneConfig(
    name="room",
    description="Indoor living room, 6.4 x 5.6 x 2.7 m, furniture, four distinct walls; 341x256.",
    scene="room", width=341, height=256, hfov_deg=57.5, trajectory=trajectories.ROOM,
    min_train_test_distance=0.04, clearance=0.25,
)
# The test cameras are >= 0.47 m above or below every training camera (heights), wherever they cross a lane.
COURTYARD_UNLIKE = dataclasses.replace(
    COURTYARD, name="courtyard_unlike",
    description="courtyard's scene and training split; test walks unlike training: diagonal crossings, eye "
                "heights 1.1 and 2.5 m, two looking sideways; 455x256.",
    test_walks=trajectories.COURTYARD_UNLIKE_TEST, min_train_test_distance=0.4,
)

# A new config, so no existing config's records change (the builder's version stays).
COURTYARD_MANY_WALKS = dataclasses.replace(
    COURTYARD, name="courtyard_many_walks",
    description="courtyard's scene, training and validation splits; twelve test walks like courtyard's on its "
                "three test lanes, each walked twice each way (1400 frames); 455x256.",
    test_walks=trajectories.COURTYARD_MANY_TEST,
)

COURTYARD_SMALL = dataclasses.replace(
    COURTYARD, name="courtyard_small", frame_stride=6,
    description="courtyard with every 6th frame of each walk (the same pixels and poses); 455x256.",
)


def make_sequences(config: SyntheticSceneConfig) -> dict[str, list[trajectories.Sequence]]:
    """The walks of ``config``'s splits (``trajectories.make_sequences`` of its trajectory and test walks)."""
    return trajectories.make_sequences(config.trajectory, config.test_walks)


def scene_arrays(name: str) -> materials.SceneArrays:
    """The scene ``name``, built once per process and registered with the renderer under ``name``."""
    if name not in _BUILT:
        if name not in scenes.SCENES:
            raise ValueError(f"synthetic_scene: unknown scene {name!r}, expected one of {sorted(scenes.SCENES)}")
        _BUILT[name] = scenes.SCENES[name]()
        renderer.register_scene(name, _BUILT[name])
    return _BUILT[name]


_BUILT: dict[str, materials.SceneArrays] = {}


def check_trajectories(config: SyntheticSceneConfig, sequences: dict) -> float:
    """Raises ValueError if cameras hit geometry or test (or validation) cameras sit on train paths; returns
    the train/test gap (m)."""
    scene = scene_arrays(config.scene)
    for split, seqs in sequences.items():
        for seq in seqs:
            p = seq.positions
            lo_e, hi_e = scene.enclosure
            inside = np.all((p > lo_e + config.clearance) & (p < hi_e - config.clearance), axis=-1)
            if not inside.all():
                raise ValueError(f"synthetic_scene/{config.name}: {seq.name} frame {int(np.argmin(inside))} is within "
                                 f"{config.clearance} m of the enclosure")
            for k, (lo, hi) in enumerate(scene.boxes):
                gap = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
                if gap.min() < config.clearance:
                    raise ValueError(f"synthetic_scene/{config.name}: {seq.name} frame {int(np.argmin(gap))} is "
                                     f"{gap.min():.3f} m from box {k}, expected >= {config.clearance} m")
    limits = {"test": config.min_train_test_distance, "validation": config.min_train_validation_distance}
    for split in sorted(set(sequences) - {"train"}):  # test, and validation where there is one
        gap = trajectories.min_train_test_distance(sequences, split)
        if gap < limits[split]:
            raise ValueError(f"synthetic_scene/{config.name}: a {split} camera is {gap:.3f} m from a train camera, "
                             f"expected >= {limits[split]} m")
    return trajectories.min_train_test_distance(sequences)


def kept_frames(config: SyntheticSceneConfig, seq: trajectories.Sequence) -> np.ndarray:
    """Frame numbers of ``seq`` kept by ``config.frame_stride`` (int array)."""
    if config.frame_stride < 1:
        raise ValueError(f"synthetic_scene/{config.name}: frame_stride must be >= 1, got {config.frame_stride}")
    return np.arange(0, len(seq.positions), config.frame_stride)


def render_frames(config: SyntheticSceneConfig, positions: np.ndarray, rotations: np.ndarray):
    """Renders (B,) poses of ``config``'s scene: yields uint8 (H, W, 3) images in order (see
    :func:`render_with_geometry`)."""
    for image, _, _ in render_with_geometry(config, positions, rotations):
        yield image


def render_with_geometry(config: SyntheticSceneConfig, positions: np.ndarray, rotations: np.ndarray):
    """Renders (B,) poses of ``config``'s scene: yields ``(image uint8 (H, W, 3), t float32 (H, W) ray
    length to the hit in metres, face int32 (H, W) face ids)`` in order.

    ``positions`` (B, 3) world metres, ``rotations`` (B, 3, 3) camera-to-world. Batches of
    ``config.render_batch`` frames run on ``config.render_threads`` threads; each frame's pixels depend only on
    its own pose.
    """
    scene_arrays(config.scene)
    k = config.intrinsics
    starts = range(0, len(positions), config.render_batch)

    def job(start):
        sl = slice(start, start + config.render_batch)
        return renderer.render(config.scene, k, positions[sl], rotations[sl], batch_size=config.render_batch)

    with concurrent.futures.ThreadPoolExecutor(max(1, config.render_threads)) as pool:
        for images, t, face in pool.map(job, starts):
            yield from zip(images, t, face)


def surface_points(config: SyntheticSceneConfig, position: np.ndarray, rotation: np.ndarray, t: np.ndarray,
                   face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frame's sample of the surface points its pixels see (``points.pad_points`` form), from the
    renderer's geometry (ray length and face of every pixel).

    ``position`` (3,) and ``rotation`` (3, 3) camera-to-world, ``t`` / ``face`` the renderer's (H, W) ray
    lengths (m) and face ids. Pixels showing the sky are skipped (those that hit a box or the ground / floor
    / walls count); at most ``features.POINTS_PER_FRAME`` of the others are taken spread over the image
    (``points.sample_pixels``), each at ``position + t R d_cam``, ``d_cam`` the unit ray through the pixel
    centre (as the renderer). The frame's ``intrinsics`` are the config's pinhole ``fx, fy, cx, cy``
    unchanged: the renderer's camera is already the contract's (OpenCV, x right, y down, looks along +z,
    pixel centres at integers, images stored at the rendered size). The union of the frames' samples is the
    scene cloud (``features.SCENE_POINTS_FILE``).
    """
    k = config.intrinsics
    sky = scene_arrays(config.scene).materials[:, materials.SKY] > 0.5
    rows, cols = np.nonzero(~sky[face])
    chosen = points_lib.sample_pixels(rows, cols, face.shape[0], face.shape[1], features_lib.POINTS_PER_FRAME)
    v, u = rows[chosen].astype(np.float64), cols[chosen].astype(np.float64)
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    world = np.asarray(position, np.float64) + t[rows[chosen], cols[chosen], None].astype(np.float64) * (
        d @ np.asarray(rotation, np.float64).T)
    return points_lib.pad_points(world.reshape(-1, 3))


@contextlib.contextmanager
def deterministic_example_serialization():
    """Serialises ``tf.train.Example`` protos with sorted map keys while active.

    TFDS writes ``example.SerializeToString()``, whose order of the feature map entries differs from
    process to process (protobuf map hashing), so two builds of the same data would write different bytes.
    ``SerializeToString(deterministic=True)`` sorts the keys; the parsed examples are unchanged.
    """
    cls = example_serializer.ExampleSerializer
    original = cls.serialize_example

    def serialize_example(self, example):
        return self.get_tf_example(example).SerializeToString(deterministic=True)

    cls.serialize_example = serialize_example
    try:
        yield
    finally:
        cls.serialize_example = original


class Builder(features_lib.WithArrayRecordCopy, tfds.core.GeneratorBasedBuilder):
    """DatasetBuilder for the rendered synthetic scenes (``synthetic_scene/courtyard``, ``synthetic_scene/room``,
    ``synthetic_scene/courtyard_unlike``, ``synthetic_scene/courtyard_many_walks``,
    ``synthetic_scene/courtyard_small``).

    Records are written as TFRecord plus an identical ArrayRecord copy (``WithArrayRecordCopy``), like the
    other pose builders, so both ``tfds.load`` and ``tfds.data_source`` work. Deterministic: the same
    version gives the same poses (float64 NumPy, quaternions by scipy) and the same image bytes (float32
    XLA:CPU, no randomness) on a given machine and jax version; examples are serialised with sorted feature
    keys (:func:`deterministic_example_serialization`), so two builds write byte-identical record files.
    """

    VERSION = tfds.core.Version("1.5.0")
    RELEASE_NOTES = {
        "1.0.0": "Initial release: courtyard and room, renderer 1.0.0.",
        "1.1.0": "Every training lane is also walked in the opposite direction (train_04...train_07, the same "
                 "1000 training frames in all); the test split is unchanged.",
        "1.2.0": "courtyard: ten training lanes 1/9 apart instead of four, each walked both ways (train_00..."
                 "train_19), 1500 training frames, radial wobble 0.04 m; the test lanes are where they were, "
                 "with new phases (350 frames). room: unchanged.",
        "1.2.1": "Quaternions computed with scipy, differences of at most ~4e-16 from 1.2.0; float32 labels identical.",
        "1.3.0": "New features points, points_valid (surface points each frame's pixels see, from the renderer's "
                 "geometry) and intrinsics (the config's pinhole); the scene cloud (union of the samples) in "
                 "scene_points.npz. Images and poses unchanged.",
        "1.4.0": "Each frame's 128 points are spread over the image (datasets.points.sample_pixels); 1.3.0 took "
                 "them evenly spaced in raster order, a step of exactly two rows, so all from one image column "
                 "near the left edge, which leaves the pose unconstrained by the reprojection loss. Images, "
                 "poses and intrinsics unchanged.",
        "1.5.0": "courtyard (and courtyard_unlike, courtyard_small): a validation split, validation_00..05, 700 "
                 "frames on lanes 1/18, 5/18, 7/18, 11/18, 13/18, 17/18, made like the test walks (halfway "
                 "between two training lanes), for choosing settings and calibrating uncertainty on frames as "
                 "far from training as test's (config.validation_mode = 'split'). The train and test splits are "
                 "unchanged; room: unchanged.",
    }
    BUILDER_CONFIGS = [COURTYARD, ROOM, COURTYARD_UNLIKE, COURTYARD_SMALL, COURTYARD_MANY_WALKS]

    def _download_and_prepare(self, dl_manager, download_config=None):
        with deterministic_example_serialization():
            return super()._download_and_prepare(dl_manager, download_config)

    def _info(self) -> tfds.core.DatasetInfo:
        config: SyntheticSceneConfig = self.builder_config
        metadata = tfds.core.MetadataDict(
            scene=config.scene,
            intrinsics=config.intrinsics.to_dict(),
            hfov_deg=float(config.hfov_deg),
            camera_convention=_CAMERA_CONVENTION,
            world_frame=_WORLD_FRAME,
            renderer_version=renderer.RENDERER_VERSION,
            frame_stride=int(config.frame_stride),
            trajectory=dataclasses.asdict(config.trajectory),
        )
        if config.test_walks is not None:  # only where set: the other configs' metadata is unchanged
            metadata["test_walks"] = dataclasses.asdict(config.test_walks)
        return self.dataset_info_from_configs(
            description=__doc__,
            features=pose_features(),
            homepage="https://arxiv.org/abs/2302.05211",
            metadata=metadata,
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        del dl_manager  # nothing to download
        config: SyntheticSceneConfig = self.builder_config
        sequences = make_sequences(config)
        gap = check_trajectories(config, sequences)
        meta = self.info.metadata
        meta["min_train_test_distance_m"] = float(gap)
        if "validation" in sequences:
            meta["min_train_validation_distance_m"] = trajectories.min_train_test_distance(sequences, "validation")
        meta["sequences"] = {s.name: {"frames": int(len(kept_frames(config, s))), "walk_frames": int(len(s.positions)),
                                      "length_m": float(s.arc[-1] + s.arc[0])}
                             for seqs in sequences.values() for s in seqs}
        meta["landmarks"] = [{"name": l.name, "point": list(l.point), "face": l.face, "color": list(l.color)}
                             for l in scenes.emblem_landmarks(scene_arrays(config.scene))]
        meta["points"] = {"points_per_frame": features_lib.POINTS_PER_FRAME,
                          "source": "renderer geometry: evenly spaced non-sky pixels, position + t * ray"}
        self._scene_points: list[np.ndarray] = []
        return {split: self._generate_examples(seqs) for split, seqs in sequences.items()}

    def _generate_examples(self, sequences):
        config: SyntheticSceneConfig = self.builder_config
        k = config.intrinsics
        for seq in sequences:
            frames = kept_frames(config, seq)
            log.info("synthetic_scene/%s: rendering %s (%d frames)", config.name, seq.name, len(frames))
            rendered = render_with_geometry(config, seq.positions[frames], seq.rotations[frames])
            for frame, (image, t, face) in zip(frames, rendered):
                path = f"{seq.name}/frame{int(frame):05d}.jpg"
                points, valid = surface_points(config, seq.positions[frame], seq.rotations[frame], t, face)
                self._scene_points.append(points[valid].astype(np.float64))
                yield path, {
                    "image": image,
                    "position": seq.positions[frame].astype(np.float64),
                    "orientation": seq.quaternions[frame].astype(np.float64),
                    "image_path": path,
                    "sequence": seq.name,
                    "frame": int(frame),
                    "points": points,
                    "points_valid": valid,
                    "intrinsics": np.array([k.fx, k.fy, k.cx, k.cy], np.float32),
                }
        points_lib.write_scene_points(self.data_path, np.concatenate(self._scene_points or [np.zeros((0, 3))]))
