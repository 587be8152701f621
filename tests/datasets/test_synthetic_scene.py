"""Tests of the ``synthetic_scene`` builder, its renderer and its trajectories.

Builds use strided configs (every 80th frame of the real walks, the same poses and pixels as the full
build) so the whole file runs in about a minute on two cores.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tensorflow_datasets as tfds
from scipy.spatial.transform import Rotation

import datasets.synthetic_scene  # noqa: F401  (registers the builder)
from datasets.synthetic_scene import camera, materials, raycast, renderer, scenes, trajectories
from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb

pytestmark = pytest.mark.slow  # renders and builds the synthetic scenes

REPO = pathlib.Path(__file__).resolve().parents[2]
STRIDE = 80
FULL = {"courtyard": ssb.COURTYARD, "room": ssb.ROOM}


def strided(name: str) -> ssb.SyntheticSceneConfig:
    return dataclasses.replace(FULL[name], name=f"{name}_stride{STRIDE}", frame_stride=STRIDE)


def build(name: str, data_dir: pathlib.Path) -> tfds.core.DatasetBuilder:
    builder = ssb.Builder(config=strided(name), data_dir=str(data_dir))
    builder.download_and_prepare()
    return builder


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """name -> (data_dir, builder, {split: list of examples}) for both strided configs."""
    out = {}
    for name in FULL:
        data_dir = tmp_path_factory.mktemp(f"tfds_{name}")
        builder = build(name, data_dir)
        examples = {split: list(builder.as_data_source(split=split)) for split in builder.info.splits}
        out[name] = (data_dir, builder, examples)
    return out


def matrices(quaternions: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) ``(w, x, y, z)`` quaternions, by scipy (``(x, y, z, w)`` order)."""
    return Rotation.from_quat(quaternions[:, [1, 2, 3, 0]]).as_matrix()


def text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def record_files(data_dir: pathlib.Path) -> dict[str, bytes]:
    files = [*data_dir.rglob("*.tfrecord-*"), *data_dir.rglob("*.array_record-*")]
    return {p.name: p.read_bytes() for p in sorted(files)}


# --- builder -------------------------------------------------------------------------------------------


def test_builder_is_registered_with_its_configs_and_a_version():
    for name in ("courtyard", "room", "courtyard_unlike", "courtyard_small", "courtyard_many_walks"):
        builder = tfds.builder(f"synthetic_scene/{name}", data_dir="/nonexistent_synthetic_scene_dir")
        assert isinstance(builder, ssb.Builder)
        assert builder.builder_config.name == name
        assert str(builder.version) == "1.5.0"
    assert [c.name for c in ssb.Builder.BUILDER_CONFIGS] == ["courtyard", "room", "courtyard_unlike", "courtyard_small",
                                                            "courtyard_many_walks"]


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_full_configs_have_the_issue_frame_counts_and_aspect(name):
    config = FULL[name]
    seqs = trajectories.make_sequences(config.trajectory)
    n_train = sum(len(s.positions) for s in seqs["train"])
    n_test = sum(len(s.positions) for s in seqs["test"])
    assert 1000 <= n_train <= 1500 and 300 <= n_test <= 500
    assert min(config.width, config.height) == 256
    aspect = {"courtyard": 16 / 9, "room": 4 / 3}[name]
    assert abs(config.width / config.height - aspect) < 0.01


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_strided_build_stores_the_walk_poses_with_the_shared_features(built, name):
    _, builder, examples = built[name]
    config = strided(name)
    seqs = trajectories.make_sequences(config.trajectory)
    assert set(builder.info.splits) == set(seqs) == {"courtyard": {"train", "test", "validation"},
                                                     "room": {"train", "test"}}[name]
    for split in seqs:
        expected = {(s.name, int(f)): s for s in seqs[split] for f in ssb.kept_frames(config, s)}
        got = examples[split]
        assert builder.info.splits[split].num_examples == len(expected) == len(got)
        assert {(text(e["sequence"]), int(e["frame"])) for e in got} == set(expected)
        for e in got:
            seq_name, frame = text(e["sequence"]), int(e["frame"])
            seq = expected[(seq_name, frame)]
            assert text(e["image_path"]) == f"{seq_name}/frame{frame:05d}.jpg"
            assert e["image"].shape == (config.height, config.width, 3) and e["image"].dtype == np.uint8
            assert e["position"].dtype == np.float64 and e["orientation"].dtype == np.float64
            np.testing.assert_array_equal(e["position"], seq.positions[frame])
            np.testing.assert_array_equal(e["orientation"], seq.quaternions[frame])
            assert abs(np.linalg.norm(e["orientation"]) - 1.0) < 1e-12 and e["orientation"][0] >= 0


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_intrinsics_and_conventions_are_in_the_reloaded_metadata(built, name):
    data_dir, _, _ = built[name]
    reloaded = ssb.Builder(config=strided(name), data_dir=str(data_dir))
    meta = reloaded.info.metadata
    k = FULL[name].intrinsics
    assert meta["intrinsics"] == json.loads(json.dumps(k.to_dict()))
    np.testing.assert_allclose(np.asarray(meta["intrinsics"]["K"]), k.matrix)
    assert meta["intrinsics"]["width"] == FULL[name].width and meta["intrinsics"]["height"] == 256
    hfov = 2 * np.degrees(np.arctan(k.width / 2 / k.fx))
    assert abs(hfov - FULL[name].hfov_deg) < 1e-9
    assert "+z" in meta["camera_convention"] and "camera-to-world" in meta["camera_convention"]
    assert meta["renderer_version"] == renderer.RENDERER_VERSION and meta["frame_stride"] == STRIDE
    assert meta["min_train_test_distance_m"] >= FULL[name].min_train_test_distance
    if name == "courtyard":
        assert meta["min_train_validation_distance_m"] >= FULL[name].min_train_validation_distance
    else:
        assert "min_train_validation_distance_m" not in meta
    assert len(meta["landmarks"]) >= 8


def test_two_builds_write_identical_record_files(built, tmp_path):
    """A second build in a fresh process (new compile, new threads) writes the same bytes."""
    first_dir, _, _ = built["courtyard"]
    code = (
        "import dataclasses, sys; import datasets.synthetic_scene.synthetic_scene_dataset_builder as ssb;"
        f"c = dataclasses.replace(ssb.COURTYARD, name='courtyard_stride{STRIDE}', frame_stride={STRIDE});"
        "ssb.Builder(config=c, data_dir=sys.argv[1]).download_and_prepare()"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, check=True, capture_output=True, timeout=600)
    first, second = record_files(first_dir), record_files(tmp_path)
    assert len(first) == 6 and first.keys() == second.keys()  # train, test, validation; TFRecord + ArrayRecord
    for key in first:
        assert first[key] == second[key], key


# --- poses versus renderer -----------------------------------------------------------------------------


def test_renders_do_not_depend_on_the_process_disabling_xla_optimisations(built):
    """A training run may set ``jax_disable_most_optimizations`` (``config.disable_most_optimizations``),
    and jit keeps what it compiled under it; the renderer compiles optimised programs regardless, so a
    dataset prepared inside such a run has a plain build's bytes. Batches of 3 are new programs here."""
    _, _, examples = built["courtyard"]
    ex = examples["test"][:3]
    positions = np.stack([e["position"] for e in ex])
    rotations = matrices(np.stack([e["orientation"] for e in ex]))
    config = strided("courtyard")
    plain = np.stack(list(ssb.render_frames(config, positions, rotations)))
    jax.config.update("jax_disable_most_optimizations", True)  # undone after the test (tests/conftest.py)
    unoptimised = dataclasses.replace(config, render_batch=3)
    np.testing.assert_array_equal(np.stack(list(ssb.render_frames(unoptimised, positions, rotations))), plain)
    assert jax.config.read("jax_disable_most_optimizations")  # the process's own setting is left as it was


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_stored_images_match_a_fresh_render_of_the_stored_pose(built, name):
    _, _, examples = built[name]
    config = strided(name)
    ex = examples["test"] + examples["train"][:6]
    positions = np.stack([e["position"] for e in ex])
    rotations = matrices(np.stack([e["orientation"] for e in ex]))
    fresh = np.stack(list(ssb.render_frames(config, positions, rotations))).astype(np.float64)
    stored = np.stack([e["image"] for e in ex]).astype(np.float64)
    err = np.abs(fresh - stored)
    assert err.mean(axis=(1, 2, 3)).max() < 2.5  # JPEG (quality 95) noise only
    psnr = 10 * np.log10(255.0**2 / ((fresh - stored) ** 2).mean(axis=(1, 2, 3)))
    assert psnr.min() > 32.0
    # A 30 cm shift of the camera changes the image far more than JPEG does.
    moved = np.stack(list(ssb.render_frames(config, positions + [0.3, 0.0, 0.0], rotations))).astype(np.float64)
    assert np.abs(moved - stored).mean() > 4 * err.mean()


def test_orientation_is_camera_to_world_in_the_scipy_convention():
    # Columns: camera right, down, forward in world coordinates (world z up), by hand for two headings.
    level = camera.look_rotation(np.array(0.0), np.array(0.0), np.array(0.0))  # looking along +x
    np.testing.assert_allclose(level, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    north = camera.look_rotation(np.array(np.pi / 2), np.array(0.0), np.array(0.0))  # looking along +y
    np.testing.assert_allclose(north, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-15)
    rng = np.random.default_rng(0)
    yaw, pitch, roll = rng.uniform(-np.pi, np.pi, 64), rng.uniform(-1.2, 1.2, 64), rng.uniform(-0.5, 0.5, 64)
    m = camera.look_rotation(yaw, pitch, roll)
    forward = m[:, :, 2]
    np.testing.assert_allclose(forward, np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # The walks store each rotation as its quaternion (w, x, y, z), w >= 0 (hand-computed values of the
    # conversion: tests/datasets/test_labels.py).
    seqs = trajectories.make_sequences(trajectories.ROOM)
    for seq in seqs["train"] + seqs["test"]:
        assert np.all(seq.quaternions[:, 0] >= 0)
        np.testing.assert_allclose(matrices(seq.quaternions), seq.rotations, atol=1e-12)


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_known_landmarks_project_where_the_renderer_sees_them(built, name):
    """Emblem centres projected with the stored pose and the metadata intrinsics (our own pinhole code,
    not the renderer's) land on pixels whose rendered ray hits that very point, unless something nearer
    hides it; never does the ray pass behind the landmark."""
    _, builder, examples = built[name]
    config = strided(name)
    meta = builder.info.metadata
    k = camera.Intrinsics(**{f: meta["intrinsics"][f] for f in ("width", "height", "fx", "fy", "cx", "cy")})
    points = np.asarray([l["point"] for l in meta["landmarks"]])
    faces = np.asarray([l["face"] for l in meta["landmarks"]])
    ex = examples["train"] + examples["test"]
    positions = np.stack([e["position"] for e in ex])
    rotations = matrices(np.stack([e["orientation"] for e in ex]))
    _, depth, face_ids = renderer.render(config.scene, k, positions, rotations)
    seen = hidden = 0
    for i in range(len(ex)):
        pc = (points - positions[i]) @ rotations[i]  # camera coordinates, R^T (X - C)
        uv = np.stack([k.fx * pc[:, 0] / pc[:, 2] + k.cx, k.fy * pc[:, 1] / pc[:, 2] + k.cy], -1)
        inside = (pc[:, 2] > 0.3) & np.all((uv > 2) & (uv < [k.width - 3, k.height - 3]), axis=-1)
        for j in np.flatnonzero(inside):
            col, row = np.round(uv[j]).astype(int)
            ray_dist = np.linalg.norm(points[j] - positions[i])
            ray = np.array([(col - k.cx) / k.fx, (row - k.cy) / k.fy, 1.0])
            ray_world = rotations[i] @ (ray / np.linalg.norm(ray))
            hit = positions[i] + depth[i, row, col] * ray_world
            normal_axis = (faces[j] % 6) // 2
            cos_inc = max(abs(ray_world[normal_axis]), 0.2)
            tol = 1.0 * ray_dist / k.fx / cos_inc + 1e-3
            if np.linalg.norm(hit - points[j]) <= tol:
                assert face_ids[i, row, col] == faces[j]
                seen += 1
            else:
                assert depth[i, row, col] < ray_dist - tol, (i, j)  # occluded, never overshot
                hidden += 1
    assert seen >= 5 and seen >= hidden / 2, (seen, hidden)


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_stored_points_are_visible_surface_points_of_a_fresh_render(built, name):
    """Each stored point, projected with the stored pose and intrinsics (our own pinhole code), lands inside
    the image on a pixel centre whose freshly rendered ray length is the point's distance, never on the sky."""
    data_dir, builder, examples = built[name]
    config = strided(name)
    k = config.intrinsics
    sky = ssb.scene_arrays(config.scene).materials[:, materials.SKY] > 0.5
    ex = examples["train"][:3] + examples["test"][:2]
    positions = np.stack([e["position"] for e in ex])
    rotations = matrices(np.stack([e["orientation"] for e in ex]))
    _, depth, face_ids = renderer.render(config.scene, k, positions, rotations)
    for i, e in enumerate(ex):
        np.testing.assert_allclose(e["intrinsics"], [k.fx, k.fy, k.cx, k.cy], rtol=1e-6)
        valid = e["points_valid"]
        assert valid.sum() == len(valid) == 128  # every frame sees far more than 128 surface pixels
        pc = (e["points"].astype(np.float64) - positions[i]) @ rotations[i]  # R^T (X - C)
        uv = np.stack([k.fx * pc[:, 0] / pc[:, 2] + k.cx, k.fy * pc[:, 1] / pc[:, 2] + k.cy], -1)
        assert np.all(pc[:, 2] > 0) and np.all((uv > -0.5) & (uv < [k.width - 0.5, k.height - 0.5]))
        col, row = np.round(uv).astype(int).T
        np.testing.assert_allclose(uv, np.stack([col, row], -1), atol=2e-3)  # on pixel centres
        distance = np.linalg.norm(e["points"].astype(np.float64) - positions[i], axis=-1)
        np.testing.assert_allclose(distance, depth[i, row, col], rtol=1e-4, atol=1e-4)
        assert not sky[face_ids[i, row, col]].any()
    cloud = np.load(pathlib.Path(builder.data_path) / "scene_points.npz")["points"]
    assert cloud.shape == (128 * sum(len(v) for v in examples.values()), 3)


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_stored_points_are_spread_over_the_image(built, name):
    """Version 1.4.0: every stored frame's points cover the image in both directions (1.3.0's raster
    sample, a step of two whole rows, put every point in one column near the left edge)."""
    _, _, examples = built[name]
    k = strided(name).intrinsics
    for e in examples["train"] + examples["test"]:
        pc = (e["points"].astype(np.float64) - e["position"]) @ matrices(e["orientation"][None].astype(np.float64))[0]
        u, v = k.fx * pc[:, 0] / pc[:, 2] + k.cx, k.fy * pc[:, 1] / pc[:, 2] + k.cy
        assert np.ptp(u) > 0.6 * k.width and np.ptp(v) > 0.6 * k.height, e["image_path"]
        assert len(np.unique(np.round(u))) > 8 and len(np.unique(np.round(v))) > 8, e["image_path"]


def _quaternion_product(a, b):
    w1, x1, y1, z1 = jnp.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = jnp.moveaxis(b, -1, 0)
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def _minimise_reprojection(t0, q0, frames, steps=3000):
    """Adam on the reprojection loss over the poses alone (a position and a rotation increment per frame;
    no network) from ``(t0, q0)``; returns the final ``(t, q)``."""
    import optax

    from posenet import reprojection

    truth = [jnp.asarray(frames[k]) for k in ("position", "orientation", "points", "points_valid", "intrinsics")]
    optimiser = optax.adam(optax.exponential_decay(0.05, steps, 1e-3))

    def pose(params):
        t, w = params
        dq = jnp.concatenate([jnp.ones_like(w[:, :1]), w / 2], -1)
        return t, _quaternion_product(q0, dq / jnp.linalg.norm(dq, axis=-1, keepdims=True))

    def loss(params):
        t, q = pose(params)
        return jnp.mean(reprojection.reprojection_error(t, q, *truth, 1000.0, 0.05)[0])

    def step(carry, _):
        params, opt = carry
        updates, opt = optimiser.update(jax.grad(loss)(params), opt, params)
        return (optax.apply_updates(params, updates), opt), None

    params = (jnp.asarray(t0), jnp.zeros_like(jnp.asarray(t0)))
    (params, _), _ = jax.lax.scan(step, (params, optimiser.init(params)), None, length=steps)
    return tuple(np.asarray(x, np.float64) for x in pose(params))


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_the_reprojection_loss_over_the_pose_alone_reaches_the_true_pose(built, name):
    """The reprojection loss works before it is judged: minimised over the pose alone, for stored frames,
    from a perturbation of 1 m and 5 degrees, it returns to the stored pose within 2 cm and 0.2 degrees."""
    _, _, examples = built[name]
    ex = examples["train"][:6] + examples["test"][:4]
    frames = {k: np.stack([e[k] for e in ex]).astype(np.float32)
              for k in ("position", "orientation", "points", "points_valid", "intrinsics")}
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(len(ex), 3))
    axis = rng.normal(size=(len(ex), 3))
    t0 = frames["position"] + direction / np.linalg.norm(direction, axis=1, keepdims=True)
    start = Rotation.from_quat(frames["orientation"][:, [1, 2, 3, 0]]) * Rotation.from_rotvec(
        np.deg2rad(5.0) * axis / np.linalg.norm(axis, axis=1, keepdims=True))
    q0 = start.as_quat()[:, [3, 0, 1, 2]]
    t, q = _minimise_reprojection(t0.astype(np.float32), jnp.asarray(q0, jnp.float32), frames)
    position_error = np.linalg.norm(t - frames["position"], axis=1)
    rotation_error = (Rotation.from_quat(q[:, [1, 2, 3, 0]]).inv()
                      * Rotation.from_quat(frames["orientation"][:, [1, 2, 3, 0]].astype(np.float64))).magnitude()
    assert position_error.max() < 0.02 and np.rad2deg(rotation_error).max() < 0.2, (position_error, rotation_error)


# --- smoothness and trajectories -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_nearby_poses_give_similar_images(name):
    config = FULL[name]
    seqs = trajectories.make_sequences(config.trajectory)["train"]
    seq = seqs[1]
    frames = np.arange(0, len(seq.positions) - 1, max(1, len(seq.positions) // 4))[:4]
    scale = 1.0 if name == "courtyard" else 0.15  # metres of a small step
    base_p, base_r = seq.positions[frames], seq.rotations[frames]
    poses = [(base_p, base_r)]
    for f in (0.02, 0.1, 0.5):
        poses.append((base_p + f * scale * np.array([1.0, 0.6, 0.0]), base_r))
    for deg in (0.05, 0.25, 1.0):  # turns about the camera's down axis (yaw)
        poses.append((base_p, base_r @ Rotation.from_rotvec([0.0, np.radians(deg), 0.0]).as_matrix()))
    poses.append((seq.positions[frames + 1], seq.rotations[frames + 1]))  # the next frame of the walk
    far = (frames + len(seq.positions) // 2) % len(seq.positions)
    poses.append((seq.positions[far], seq.rotations[far]))  # half a lap away
    images = [np.stack(list(ssb.render_frames(config, p, r))).astype(np.float64) for p, r in poses]
    diff = [np.abs(img - images[0]).mean(axis=(1, 2, 3)) for img in images[1:]]
    tiny, small, medium, turn_tiny, turn_small, turn_medium, next_frame, far_away = diff
    assert np.all(tiny < small) and np.all(small < medium)  # grows with the displacement
    assert np.all(turn_tiny < turn_small) and np.all(turn_small < turn_medium)  # and with the turn
    assert np.all(tiny < 3.0) and np.all(turn_tiny < 3.0)  # 2 cm or 0.05 deg: a few grey levels
    # Consecutive frames of a walk (0.4-0.8 m and up to 16 deg apart) look alike, half a lap away does not.
    assert np.all(next_frame < 0.8 * far_away) and np.all(medium < far_away)


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_test_walks_stay_off_the_training_walks_but_inside_their_coverage(name):
    config = FULL[name]
    seqs = trajectories.make_sequences(config.trajectory)
    gap = trajectories.min_train_test_distance(seqs)
    assert gap >= config.min_train_test_distance
    assert ssb.check_trajectories(config, seqs) == gap
    train = np.concatenate([s.positions for s in seqs["train"]])
    test = np.concatenate([s.positions for s in seqs["test"]])
    nearest = np.min(np.linalg.norm(test[:, None] - train[None], axis=-1), axis=1)
    lane_step = np.max(np.asarray(config.trajectory.outer) - np.asarray(config.trajectory.inner)) / (
        len(config.trajectory.train_lanes) + len(config.trajectory.test_lanes) - 1)
    assert nearest.max() < 2.0 * lane_step  # every test camera is between two training lanes
    # Consecutive frames are close: a walk, not a jump (courtyard: 1500 frames on 20 walks, 0.76 m apart).
    for s in seqs["train"] + seqs["test"]:
        steps = np.linalg.norm(np.diff(s.positions, axis=0), axis=-1)
        assert steps.max() < 3 * np.median(steps) and steps.max() < 0.8
        angles = np.degrees((Rotation.from_matrix(s.rotations[1:]).inv() * Rotation.from_matrix(s.rotations[:-1])).magnitude())
        assert angles.max() < 18.0 and np.median(angles) < 10.0  # degrees between consecutive frames


def _travel_sign(seq: trajectories.Sequence) -> float:
    """+1 for a counter-clockwise walk around the scene centre (seen from above), -1 for clockwise."""
    xy, v = seq.positions[:-1, :2], np.diff(seq.positions[:, :2], axis=0)
    return float(np.sign(np.mean(xy[:, 0] * v[:, 1] - xy[:, 1] * v[:, 0])))


def _lane_fraction(cfg: trajectories.TrajectoryConfig, xy: np.ndarray) -> np.ndarray:
    """Lane fraction (0 inner, 1 outer) of the superellipse through each point (n, 2), by bisection."""
    inner, outer = np.asarray(cfg.inner), np.asarray(cfg.outer)
    lo, hi = np.full(len(xy), -1.0), np.full(len(xy), 2.0)
    for _ in range(60):
        mid = (lo + hi) / 2
        outside = np.sum(np.abs((xy - cfg.center) / (inner + mid[:, None] * (outer - inner))) ** cfg.exponent, axis=1) > 1
        lo, hi = np.where(outside, mid, lo), np.where(outside, hi, mid)
    return (lo + hi) / 2


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_every_training_lane_is_walked_in_both_directions(name):
    cfg = FULL[name].trajectory
    assert cfg.return_walks
    seqs = trajectories.make_sequences(cfg)
    lanes = len(cfg.train_lanes)
    assert [s.name for s in seqs["train"]] == [f"train_{i:02d}" for i in range(2 * lanes)]
    for i, fraction in enumerate(cfg.train_lanes):
        there, back = seqs["train"][i], seqs["train"][lanes + i]
        assert _travel_sign(there) == -_travel_sign(back) != 0
        for seq in (there, back):  # both walk lane i
            assert abs(np.median(_lane_fraction(cfg, seq.positions[:, :2])) - fraction) < 0.05
        assert np.linalg.norm(there.positions[0] - back.positions[0]) > 0.5  # own phases: another start


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_every_test_camera_has_training_frames_near_it_in_both_directions(name):
    """The test walks see each place one way or the other; training must have seen it both ways, within
    one lane spacing across and about a frame spacing along the walk."""
    cfg = FULL[name].trajectory
    seqs = trajectories.make_sequences(cfg)
    lane_step = np.max(np.asarray(cfg.outer) - np.asarray(cfg.inner)) / (len(cfg.train_lanes) - 1)
    test = np.concatenate([s.positions[:, :2] for s in seqs["test"]])
    spacing = max(np.median(np.linalg.norm(np.diff(s.positions, axis=0), axis=-1)) for s in seqs["train"])
    for sign in (1.0, -1.0):
        walks = [s for s in seqs["train"] if _travel_sign(s) == sign]
        train = np.concatenate([s.positions[:, :2] for s in walks])
        nearest = np.min(np.linalg.norm(test[:, None] - train[None], axis=-1), axis=1)
        assert nearest.max() < lane_step + spacing, (sign, nearest.max())


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_test_walks_do_not_depend_on_the_training_walks(name):
    cfg = FULL[name].trajectory
    plain = dataclasses.replace(cfg, return_walks=False)
    new, old = trajectories.make_sequences(cfg), trajectories.make_sequences(plain)
    assert len(old["train"]) == len(cfg.train_lanes) and len(new["test"]) == len(old["test"])
    for a, b in zip(new["test"], old["test"]):
        assert a.name == b.name
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.quaternions, b.quaternions)
    assert sum(len(s.positions) for s in new["train"]) == sum(len(s.positions) for s in old["train"]) == cfg.train_frames


def test_cameras_inside_geometry_are_refused():
    bad = dataclasses.replace(trajectories.COURTYARD, inner=(0.5, 0.5))  # the first lane crosses the monument
    config = dataclasses.replace(ssb.COURTYARD, name="bad_courtyard", trajectory=bad)
    with pytest.raises(ValueError, match=r"train_00 frame \d+ is .* m from box \d+, expected >= 1.0 m"):
        ssb.check_trajectories(config, trajectories.make_sequences(bad))
    overlap = dataclasses.replace(trajectories.ROOM, test_lanes=(0.0, 0.5, 0.75), test_heights=(1.50, 1.545, 1.555))  # on train_00
    config = dataclasses.replace(ssb.ROOM, name="bad_room", trajectory=overlap)
    with pytest.raises(ValueError, match=r"a test camera is 0\.\d+ m from a train camera, expected >= 0.04 m"):
        ssb.check_trajectories(config, trajectories.make_sequences(overlap))


def test_every_wall_and_facade_has_its_own_look():
    """No symmetric ambiguity: the room's four walls and the courtyard's facades that carry emblems all
    have different materials, and the emblems come in many different colours."""
    for name, min_faces in (("courtyard", 9), ("room", 4)):
        scene = ssb.scene_arrays(name)
        faces = range(0, 4) if name == "room" else range(6, scene.materials.shape[0])
        rows = []
        for f in faces:
            row = scene.materials[f]
            has_emblem = row[materials.EMBLEM0] != materials.EMBLEM_NONE
            if (f % 6) // 2 != 2 and row[materials.SKY] == 0 and (name == "room" or has_emblem):
                rows.append(row)
        rows = np.asarray(rows)
        assert len(rows) >= min_faces
        assert len(np.unique(rows, axis=0)) == len(rows)
        emblem_colors = {tuple(l.color) for l in scenes.emblem_landmarks(scene)}
        assert len(emblem_colors) >= 8


def test_renderer_matches_a_direct_ray_box_intersection():
    """``cast`` agrees with a plain NumPy slab test on random rays (distance and face)."""
    scene = ssb.scene_arrays("room")
    rng = np.random.default_rng(1)
    o = np.tile([[0.3, -1.2, 1.5]], (512, 1)).astype(np.float32)
    d = rng.normal(size=(512, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    t, face = jax.jit(lambda o, d: raycast.cast(scene, o, d))(o, d)
    boxes = np.concatenate([scene.boxes])
    for i in range(len(o)):
        best, best_face = np.inf, -1
        with np.errstate(divide="ignore", invalid="ignore"):
            t_exit = np.where(d[i] > 0, (scene.enclosure[1] - o[i]) / d[i], (scene.enclosure[0] - o[i]) / d[i])
        best = t_exit.min()
        a = int(np.argmin(t_exit))
        best_face = 2 * a + int(d[i, a] > 0)
        for kk, (lo, hi) in enumerate(boxes):
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (lo - o[i]) / d[i], (hi - o[i]) / d[i]
            near, far = np.minimum(t1, t2).max(), np.maximum(t1, t2).min()
            if near <= far and 0 < near < best:
                best = near
                a = int(np.argmax(np.minimum(t1, t2)))
                best_face = 6 * (kk + 1) + 2 * a + int(d[i, a] < 0)
        np.testing.assert_allclose(t[i], best, rtol=1e-5, atol=1e-5)
        assert face[i] == best_face


# --- the courtyard's validation split (1.5.0) -----------------------------------------------------------


def _nearest_training_distance(seqs: dict, split: str) -> np.ndarray:
    """(N,) distance (m) from each camera of ``split`` to the nearest training camera."""
    train = np.concatenate([s.positions for s in seqs["train"]])
    cams = np.concatenate([s.positions for s in seqs[split]])
    return np.array([np.linalg.norm(train - c, axis=1).min() for c in cams])


def test_courtyard_validation_walks_are_as_far_from_training_as_the_test_walks():
    seqs = trajectories.make_sequences(trajectories.COURTYARD)
    assert [s.name for s in seqs["validation"]] == [f"validation_{i:02d}" for i in range(6)]
    assert sum(len(s.positions) for s in seqs["validation"]) == trajectories.COURTYARD.validation_frames == 700
    validation, test = _nearest_training_distance(seqs, "validation"), _nearest_training_distance(seqs, "test")
    assert abs(np.median(validation) / np.median(test) - 1.0) < 0.1  # both about 0.25 m
    assert validation.min() >= ssb.COURTYARD.min_train_validation_distance
    # every validation lane lies halfway between two training lanes, none on a test lane, and they span the
    # test lanes' range from inside and outside
    train_lanes, test_lanes = trajectories.COURTYARD.train_lanes, trajectories.COURTYARD.test_lanes
    for lane in trajectories.COURTYARD.validation_lanes:
        assert min(abs(lane - t) for t in train_lanes) == pytest.approx(1 / 18)
        assert min(abs(lane - t) for t in test_lanes) > 0.1
    assert min(trajectories.COURTYARD.validation_lanes) < min(test_lanes) < max(test_lanes) < max(
        trajectories.COURTYARD.validation_lanes)
    heights = np.concatenate([s.positions[:, 2] for s in seqs["validation"]])
    assert min(trajectories.COURTYARD.train_heights) - 0.05 < heights.min() < heights.max() < 1.8


def test_the_validation_lanes_leave_the_training_and_test_walks_unchanged():
    """1.5.0 added the validation walks: every training and test walk keeps its 1.4.0 poses exactly."""
    without = dataclasses.replace(trajectories.COURTYARD, validation_lanes=(), validation_heights=(),
                                  validation_frames=0)
    old, new = trajectories.make_sequences(without), trajectories.make_sequences(trajectories.COURTYARD)
    assert set(old) == {"train", "test"} and set(new) == {"train", "test", "validation"}
    for split in ("train", "test"):
        for a, b in zip(old[split], new[split], strict=True):
            assert a.name == b.name
            np.testing.assert_array_equal(a.positions, b.positions)
            np.testing.assert_array_equal(a.rotations, b.rotations)


def test_the_room_has_no_validation_split_and_bad_validation_lanes_are_refused():
    assert set(trajectories.make_sequences(trajectories.ROOM)) == {"train", "test"}
    with pytest.raises(ValueError, match=r"validation_lanes has 6, validation_heights 2"):
        trajectories.make_sequences(dataclasses.replace(trajectories.COURTYARD, validation_heights=(1.6, 1.7)))
    with pytest.raises(ValueError, match=r"validation_frames = 2, expected at least one frame per validation lane"):
        trajectories.make_sequences(dataclasses.replace(trajectories.COURTYARD, validation_frames=2))


# --- courtyard_many_walks: twelve more test walks like courtyard's ------------------------------------


MANY = ssb.COURTYARD_MANY_WALKS


def _counter_clockwise(seq: trajectories.Sequence) -> bool:
    """Whether a lane walk goes round the centre counter-clockwise, seen from above (z up)."""
    xy, move = seq.positions[:-1, :2], np.diff(seq.positions[:, :2], axis=0)
    return bool(np.mean(xy[:, 0] * move[:, 1] - xy[:, 1] * move[:, 0]) > 0)


def test_many_walks_keep_courtyards_training_and_validation_walks_and_are_made_like_its_test_walks():
    courtyard, many = ssb.make_sequences(ssb.COURTYARD), ssb.make_sequences(MANY)
    for split in ("train", "validation"):
        for a, b in zip(courtyard[split], many[split], strict=True):
            assert a.name == b.name
            np.testing.assert_array_equal(a.positions, b.positions)
            np.testing.assert_array_equal(a.rotations, b.rotations)
    assert [s.name for s in many["test"]] == [f"test_{i:02d}" for i in range(12)]
    assert sum(len(s.positions) for s in many["test"]) == 1400
    # as far from training as courtyard's test walks, on its test lanes, heights inside the training range
    new, old = _nearest_training_distance(many, "test"), _nearest_training_distance(courtyard, "test")
    assert abs(np.median(new) / np.median(old) - 1.0) < 0.1
    assert new.min() >= MANY.min_train_test_distance
    assert set(trajectories.COURTYARD_MANY_TEST.lanes) == set(trajectories.COURTYARD.test_lanes)
    heights = np.concatenate([s.positions[:, 2] for s in many["test"]])
    assert min(trajectories.COURTYARD.train_heights) - 0.05 < heights.min() < heights.max() < 1.8
    # each test lane walked twice each way, every walk with its own start and phases (none repeats another)
    by_lane: dict[float, list[bool]] = {}
    for lane, seq in zip(trajectories.COURTYARD_MANY_TEST.lanes, many["test"]):
        by_lane.setdefault(lane, []).append(_counter_clockwise(seq))
    assert all(sorted(ways) == [False, False, True, True] for ways in by_lane.values())
    starts = np.array([s.positions[0, :2] for s in many["test"] + courtyard["test"]])
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(len(starts), 1)]
    assert gaps.min() > 0.5


def test_lane_walks_are_refused_with_mismatched_lengths_or_too_few_frames():
    walks = trajectories.COURTYARD_MANY_TEST
    with pytest.raises(ValueError, match=r"12 lanes, 2 heights, 12 directions"):
        trajectories.make_sequences(trajectories.COURTYARD, dataclasses.replace(walks, heights=(1.6, 1.7)))
    with pytest.raises(ValueError, match=r"frames = 5, expected at least one per walk \(12\)"):
        trajectories.make_sequences(trajectories.COURTYARD, dataclasses.replace(walks, frames=5))


# --- courtyard_unlike: courtyard's training walks, test walks unlike them -------------------------------


UNLIKE = ssb.COURTYARD_UNLIKE


def _view_off_walk_deg(seq: trajectories.Sequence) -> np.ndarray:
    """(n - 1,) angle (deg) in the ground plane between the camera's optical axis (third column of R) and
    the direction the camera centre moves to the next frame."""
    move = np.diff(seq.positions[:, :2], axis=0)
    view = seq.rotations[:-1, :2, 2]
    cos = np.sum(move * view, -1) / (np.linalg.norm(move, axis=-1) * np.linalg.norm(view, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_unlike_training_walks_are_the_courtyards_exactly():
    courtyard, unlike = trajectories.make_sequences(trajectories.COURTYARD), ssb.make_sequences(UNLIKE)
    assert UNLIKE.trajectory is ssb.COURTYARD.trajectory and ssb.COURTYARD.test_walks is None
    assert [s.name for s in unlike["train"]] == [s.name for s in courtyard["train"]]
    for a, b in zip(courtyard["train"], unlike["train"]):
        for field in ("positions", "rotations", "quaternions", "arc"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    for field in ("scene", "width", "height", "hfov_deg", "frame_stride", "clearance"):
        assert getattr(UNLIKE, field) == getattr(ssb.COURTYARD, field), field
    # courtyard's own test walks are still the lanes (the config without test_walks is unchanged).
    for a, b in zip(courtyard["test"], ssb.make_sequences(ssb.COURTYARD)["test"]):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.quaternions, b.quaternions)


def test_unlike_test_walks_differ_from_training_in_height_view_and_path():
    seqs = ssb.make_sequences(UNLIKE)
    cfg = UNLIKE.trajectory
    test, train = seqs["test"], seqs["train"]
    assert [s.name for s in test] == [f"test_{i:02d}" for i in range(4)]
    assert 300 <= sum(len(s.positions) for s in test) <= 350
    # Heights: every test camera is at least 0.4 m above or below every training camera.
    train_z = np.concatenate([s.positions[:, 2] for s in train])
    for s in test:
        z = s.positions[:, 2]
        assert min(np.abs(z - train_z.min()).min(), np.abs(z - train_z.max()).min()) > 0.4
        assert z.max() < train_z.min() or z.min() > train_z.max()
    assert {round(float(np.median(s.positions[:, 2])), 1) for s in test} == {1.1, 2.5}
    # Viewing direction: training looks along the walk (within ~30 deg), two test walks look sideways.
    assert max(np.percentile(_view_off_walk_deg(s), 99) for s in train) < 35.0
    off = [float(np.median(_view_off_walk_deg(s))) for s in test]
    assert sorted(off) == pytest.approx([0.0, 0.0, 90.0, 90.0], abs=2.0)
    # Paths: each test walk goes corner to corner (opposite quadrants), crossing every training lane from
    # outside the outermost (lane fraction > 1) to inside the innermost (< 0) and out again.
    for s in test:
        start, end = s.positions[0, :2], s.positions[-1, :2]
        assert np.all(np.sign(start) == -np.sign(end)) and np.linalg.norm(end - start) > 30.0
        fraction = _lane_fraction(cfg, s.positions[:, :2])
        assert fraction[0] > 1.0 and fraction[-1] > 1.0 and fraction.min() < 0.0
    # A walk, not a jump: frames about 0.4 m apart, the view turning at most a few degrees a frame.
    for s in test:
        steps = np.linalg.norm(np.diff(s.positions, axis=0), axis=-1)
        assert steps.max() < 0.45 and steps.min() > 0.35
        turns = Rotation.from_matrix(s.rotations[1:]).inv() * Rotation.from_matrix(s.rotations[:-1])
        assert np.degrees(turns.magnitude()).max() < 5.0
        np.testing.assert_allclose(matrices(s.quaternions), s.rotations, atol=1e-12)
        assert np.all(s.quaternions[:, 0] >= 0)


def test_unlike_cameras_pass_the_clearance_and_train_test_distance_checks():
    seqs = ssb.make_sequences(UNLIKE)
    gap = ssb.check_trajectories(UNLIKE, seqs)
    assert gap == trajectories.min_train_test_distance(seqs) >= UNLIKE.min_train_test_distance == 0.4
    # The straight diagonal through the monument is refused: polyline corners are what keep it clear.
    diagonal = trajectories.PolylineWalk(waypoints=((-13.0, -9.75), (13.0, 9.75)), height=2.5)
    straight = dataclasses.replace(UNLIKE.test_walks, walks=(diagonal,))
    bad = dataclasses.replace(UNLIKE, name="bad_unlike", test_walks=straight)
    with pytest.raises(ValueError, match=r"test_00 frame \d+ is .* m from box \d+, expected >= 1.0 m"):
        ssb.check_trajectories(bad, ssb.make_sequences(bad))


def test_polyline_walk_by_hand():
    """Two frames on one 4 m segment along +y: at arc 1 and 3 m, height 2 m (no bob), looking 90 deg left
    of the walk, i.e. along -x."""
    walks = trajectories.PolylineWalks(walks=(trajectories.PolylineWalk(((1.0, 0.0), (1.0, 4.0)), 2.0, look=90.0),),
                                       frames=2, turn=0.5, bob=0.0, step=1.0)
    (seq,) = trajectories.polyline_sequences(walks)
    assert seq.name == "test_00"
    np.testing.assert_allclose(seq.positions, [[1.0, 1.0, 2.0], [1.0, 3.0, 2.0]])
    np.testing.assert_allclose(seq.arc, [1.0, 3.0])
    np.testing.assert_allclose(seq.rotations[:, :, 2], [[-1.0, 0.0, 0.0]] * 2, atol=1e-12)  # forward
    np.testing.assert_allclose(seq.rotations[:, :, 1], [[0.0, 0.0, -1.0]] * 2, atol=1e-12)  # down
    with pytest.raises(ValueError, match="at least two"):
        one_point = trajectories.PolylineWalk(waypoints=((0.0, 0.0),), height=1.0)
        trajectories.polyline_sequences(dataclasses.replace(walks, walks=(one_point,)))


@pytest.fixture(scope="module")
def unlike_built(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("tfds_courtyard_unlike")
    config = dataclasses.replace(UNLIKE, name=f"courtyard_unlike_stride{STRIDE}", frame_stride=STRIDE)
    builder = ssb.Builder(config=config, data_dir=str(data_dir))
    builder.download_and_prepare()
    return data_dir, builder, config


def test_unlike_build_stores_courtyards_training_records_byte_for_byte(built, unlike_built):
    courtyard_dir, courtyard_builder, _ = built["courtyard"]
    data_dir, builder, config = unlike_built
    mine, courtyard = ({k: v for k, v in record_files(d).items() if "-train." in k} for d in (data_dir, courtyard_dir))
    assert len(mine) == 2 and mine == courtyard  # TFRecord + ArrayRecord, the same bytes
    assert "test_walks" not in courtyard_builder.info.metadata  # only the new config records its test walks
    seqs = ssb.make_sequences(config)
    expected = {(s.name, int(f)): s for s in seqs["test"] for f in ssb.kept_frames(config, s)}
    got = list(builder.as_data_source(split="test"))
    assert {(text(e["sequence"]), int(e["frame"])) for e in got} == set(expected) and len(got) == len(expected)
    for e in got:
        seq = expected[(text(e["sequence"]), int(e["frame"]))]
        np.testing.assert_array_equal(e["position"], seq.positions[int(e["frame"])])
        np.testing.assert_array_equal(e["orientation"], seq.quaternions[int(e["frame"])])
    meta = ssb.Builder(config=config, data_dir=str(data_dir)).info.metadata
    assert meta["min_train_test_distance_m"] >= 0.4
    assert [w["height"] for w in meta["test_walks"]["walks"]] == [w.height for w in UNLIKE.test_walks.walks]


def test_many_walks_build_stores_its_lane_walks_and_records_them_in_the_metadata(tmp_path):
    config = dataclasses.replace(MANY, name=f"courtyard_many_walks_stride{STRIDE}", frame_stride=STRIDE)
    builder = ssb.Builder(config=config, data_dir=str(tmp_path))
    builder.download_and_prepare()
    seqs = ssb.make_sequences(config)
    expected = {(s.name, int(f)): s for s in seqs["test"] for f in ssb.kept_frames(config, s)}
    got = list(builder.as_data_source(split="test"))
    assert {(text(e["sequence"]), int(e["frame"])) for e in got} == set(expected) and len(got) == len(expected)
    for e in got:
        seq = expected[(text(e["sequence"]), int(e["frame"]))]
        np.testing.assert_array_equal(e["position"], seq.positions[int(e["frame"])])
    meta = ssb.Builder(config=config, data_dir=str(tmp_path)).info.metadata
    assert meta["test_walks"]["lanes"] == list(MANY.test_walks.lanes)
    assert meta["test_walks"]["clockwise"] == list(MANY.test_walks.clockwise)
    assert len(builder.as_data_source(split="validation")) > 0  # courtyard's validation split is kept


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_lane_fraction_inverts_the_lane_superellipse(name):
    cfg = FULL[name].trajectory
    fractions = np.array([[-0.5, 0.0, 1 / 6], [0.5, 1.0, 1.7]])  # (2, 3): batch axes kept
    theta = np.linspace(0.0, 2.0 * np.pi, 7)[:, None, None]
    a = np.asarray(cfg.inner) + fractions[..., None] * (np.asarray(cfg.outer) - np.asarray(cfg.inner))
    e = 2.0 / cfg.exponent
    unit = np.stack([np.sign(np.cos(theta)) * np.abs(np.cos(theta)) ** e,
                     np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** e], axis=-1)  # (7, 1, 1, 2)
    xy = np.asarray(cfg.center) + unit * a  # (7, 2, 3, 2) on lanes `fractions`
    got = trajectories.lane_fraction(cfg, xy)
    assert got.shape == (7, 2, 3)
    np.testing.assert_allclose(got, np.broadcast_to(fractions, got.shape), atol=1e-9)
    assert trajectories.lane_fraction(cfg, np.asarray(cfg.center)) < -0.5  # inside every lane: the smallest f


@pytest.mark.parametrize("name", ["courtyard", "room"])
def test_every_walk_reads_as_its_own_lane(name):
    cfg = FULL[name].trajectory
    tolerance = 1.5 * cfg.wobble / float(np.min(np.asarray(cfg.outer) - np.asarray(cfg.inner)))
    lanes = {"train": cfg.train_lanes, "validation": cfg.validation_lanes, "test": cfg.test_lanes}
    for split, walks in trajectories.make_sequences(cfg).items():
        for walk in walks:
            lane = lanes[split][int(walk.name.split("_")[1]) % len(lanes[split])]
            f = trajectories.lane_fraction(cfg, walk.positions[:, :2])
            assert np.max(np.abs(f - lane)) < tolerance, (split, walk.name)


def test_lane_fraction_needs_an_outer_lane_outside_the_inner():
    with pytest.raises(ValueError, match="needs outer > inner"):
        trajectories.lane_fraction(dataclasses.replace(trajectories.ROOM, outer=(1.0, 2.0)), np.zeros(2))
