"""Your own scene, before COLMAP: every photo decoded and described, EXIF orientation applied once, the
camera rule, a known calibration, the scene directory's ownership rule (the user's files are never
touched) and the arguments checked first. No COLMAP run here (tests/experiments/test_reconstruction.py)."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
from PIL import Image

from experiments.own_scene import cameras, inputs, pairs as pairs_lib, reconstruction, scene_dir
from experiments.own_scene.check import store_rotated


def _picture(width=64, height=48, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 255, (height // 8, width // 8, 3)).repeat(8, 0).repeat(8, 1)).astype(np.uint8)


def _photos(folder, count, size=(64, 48), exif=None):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        image = Image.fromarray(_picture(*size, seed=i))
        extra = {}
        if exif:
            tags = Image.Exif()
            for key, value in exif.items():
                tags[key] = value
            extra["exif"] = tags.tobytes()
        image.save(folder / f"img{i}.jpg", quality=95, **extra)
    return folder


def hashes(root) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``root``."""
    out = {}
    for base, _, files in os.walk(root):
        for name in files:
            path = os.path.join(base, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, root)] = hashlib.sha256(f.read()).hexdigest()
    return out


# --- the photos ------------------------------------------------------------------------------------


def test_every_photo_is_decoded_whole_and_a_truncated_one_is_named(tmp_path):
    folder = _photos(tmp_path / "photos", 12)
    data = (folder / "img3.jpg").read_bytes()
    (folder / "img3.jpg").write_bytes(data[: len(data) // 2])  # truncated: PIL's verify() passes it
    with Image.open(folder / "img3.jpg") as image:
        image.verify()
    with pytest.raises(ValueError, match=r"1 files are not readable images: img3.jpg \(.*truncated.*--skip_unreadable"):
        inputs.scan(str(folder))
    found = inputs.scan(str(folder), skip_unreadable=True)
    assert "img3.jpg" not in found.names and len(found.photos) == 11
    assert [n for n, _ in found.unreadable] == ["img3.jpg"]


def test_other_files_are_listed_and_file_managers_files_passed_over(tmp_path):
    folder = _photos(tmp_path / "photos", 10)
    (folder / "notes.txt").write_text("a walk around the yard")
    (folder / "clip.mov").write_bytes(b"\x00" * 10)
    (folder / ".DS_Store").write_bytes(b"\x00")
    (folder / "Thumbs.db").write_bytes(b"\x00")
    found = inputs.scan(str(folder))
    assert found.other_files == ("clip.mov", "notes.txt") and len(found.photos) == 10
    with pytest.raises(ValueError, match=r"3 readable images .* at least 10"):
        inputs.scan(str(_photos(tmp_path / "few", 3)), min_images=10)
    with pytest.raises(ValueError, match="not a folder"):
        inputs.scan(str(tmp_path / "missing"))


def test_exif_orientation_device_and_focal_are_read(tmp_path):
    folder = _photos(tmp_path / "photos", 1, size=(64, 48))
    store_rotated(str(folder / "img0.jpg"), 6)
    photo = inputs.read_photo(str(folder / "img0.jpg"), "img0.jpg")
    assert photo.orientation == 6 and photo.rotated and photo.size == (64, 48)  # upright size, as a viewer shows it
    with Image.open(folder / "img0.jpg") as stored:
        assert stored.size == (48, 64)  # the pixels are stored turned
    tags = Image.Exif()
    tags[inputs.MAKE_TAG], tags[inputs.MODEL_TAG] = "Pixel", "7a"
    tags.get_ifd(inputs.EXIF_IFD)[inputs.FOCAL_TAG] = 4.38
    Image.fromarray(_picture()).save(folder / "tagged.jpg", exif=tags.tobytes())
    tagged = inputs.read_photo(str(folder / "tagged.jpg"), "tagged.jpg")
    assert (tagged.make, tagged.model, tagged.focal_mm, tagged.rotated) == ("Pixel", "7a", pytest.approx(4.38), False)


def test_heic_photos_are_read_upright_or_named_as_needing_pillow_heif(tmp_path, monkeypatch):
    pytest.importorskip("pillow_heif")
    folder = _photos(tmp_path / "photos", 10)
    assert inputs.register_heif()
    Image.fromarray(_picture(seed=99)).save(folder / "IMG_0001.HEIC")
    found = inputs.scan(str(folder))
    heic = next(p for p in found.photos if p.heif)
    assert heic.name == "IMG_0001.HEIC" and heic.size == (64, 48) and inputs.staged_name(heic) == "IMG_0001.HEIC.jpg"
    monkeypatch.setattr(inputs, "register_heif", lambda: False)
    with pytest.raises(ValueError, match=r"1 HEIC/HEIF photos \(e.g. IMG_0001.HEIC\) need pillow-heif"):
        inputs.scan(str(folder))


def test_rotated_photos_are_written_upright_once_and_the_others_copied_untouched(tmp_path):
    folder = _photos(tmp_path / "scene" / "images", 10)
    upright = {f"img{i}.jpg": np.asarray(Image.open(folder / f"img{i}.jpg")) for i in range(10)}
    for i, tag in zip((1, 4, 7), (3, 6, 8)):
        store_rotated(str(folder / f"img{i}.jpg"), tag)
    (folder / "with space.jpg").write_bytes((folder / "img0.jpg").read_bytes())
    before = hashes(folder)
    found = inputs.scan(str(folder))
    assert inputs.needs_staging(found)
    root, names, summary = inputs.stage(found, str(tmp_path / "scene"))
    assert root == str(tmp_path / "scene" / inputs.UPRIGHT_DIR) and names["with space.jpg"] == "with_space.jpg"
    assert summary["rotated"] == 3 and summary["orientations"] == {3: 1, 6: 1, 8: 1}
    for name, picture in upright.items():
        with Image.open(os.path.join(root, names[name])) as staged:
            assert staged.getexif().get(inputs.ORIENTATION_TAG, 1) == 1  # applied, the tag dropped
            error = np.abs(np.asarray(staged, np.float64) - picture).mean()  # JPEG twice, upright
            assert error < 15 < 3 * 15 < np.abs(np.asarray(staged, np.float64) - picture[::-1]).mean(), (name, error)
    assert (folder / "img0.jpg").read_bytes() == open(os.path.join(root, "img0.jpg"), "rb").read()  # copied as is
    assert hashes(folder) == before  # the photos are only read
    again = inputs.stage(found, str(tmp_path / "scene"))[2]
    assert again["written"] == 0 and again["copied"] == 0  # a resumed run keeps its copies


def test_upright_photos_are_read_where_they_are():
    found = inputs.Inputs("photos", (inputs.Photo("a.jpg", (64, 48)), inputs.Photo("b/c.png", (64, 48))))
    assert not inputs.needs_staging(found)
    assert inputs.stage(found, "unused")[:2] == ("photos", {"a.jpg": "a.jpg", "b/c.png": "b/c.png"})


# --- cameras ---------------------------------------------------------------------------------------


def _photo(name, size=(4000, 3000), make=None, model=None, focal=None):
    return inputs.Photo(name, size, make=make, model=model, focal_mm=focal)


def test_auto_gives_one_camera_per_device_size_and_focal_and_per_folder_and_size_without_exif():
    phone = [_photo(f"a{i}.jpg", make="Apple", model="iPhone 13", focal=5.1) for i in range(3)]
    zoomed = [_photo("z.jpg", make="Apple", model="iPhone 13", focal=9.0)]
    other = [_photo("o.jpg", (4032, 3024), make="Google", model="Pixel 7", focal=6.8)]
    portrait = [_photo("p.jpg", (3000, 4000), make="Apple", model="iPhone 13", focal=5.1)]
    video = [_photo(f"walk/frame_{i:05d}.jpg", (1920, 1080)) for i in range(4)]
    internet = [_photo("web/1.jpg", (1024, 768)), _photo("web/2.jpg", (800, 600)), _photo("web/3.jpg", (1024, 768))]
    groups = cameras.camera_groups(phone + zoomed + other + portrait + video + internet)
    assert [[p.name for p in g] for g in groups] == [
        ["a0.jpg", "a1.jpg", "a2.jpg"], ["z.jpg"], ["o.jpg"], ["p.jpg"], [p.name for p in video],
        ["web/1.jpg", "web/3.jpg"], ["web/2.jpg"]]
    assert len(cameras.camera_groups(phone + zoomed, "per_image")) == 4
    assert len(cameras.camera_groups(phone + zoomed, "single")) == 1
    assert len(cameras.camera_groups(video + [_photo("x/y.jpg", (1920, 1080))], "per_folder")) == 2
    with pytest.raises(ValueError, match=r"--camera_mode=single: one camera for photos of 2 sizes"):
        cameras.camera_groups(phone + other, "single")
    with pytest.raises(ValueError, match="--camera_mode=zoom"):
        cameras.camera_groups(phone, "zoom")


def test_a_known_calibration_is_one_fixed_camera_in_colmaps_pixel_convention():
    known = cameras.parse_intrinsics("500 510 319.5 239.5")
    assert known == cameras.Intrinsics("PINHOLE", (500.0, 510.0, 320.0, 240.0))
    assert cameras.parse_intrinsics("500 510 320 240 -0.1 0.01 0 0").model == "OPENCV"
    for bad in ("500 510 320", "a b c d", "-1 510 320 240", "1 2 3 4 5"):
        with pytest.raises(ValueError, match="--intrinsics"):
            cameras.parse_intrinsics(bad)
    photos = [_photo("a.jpg"), _photo("b.jpg", make="X", model="Y")]
    assert len(cameras.camera_groups(photos, "auto", known)) == 1  # one camera, whatever EXIF says
    with pytest.raises(ValueError, match="cannot go with --camera_mode=per_image"):
        cameras.camera_groups(photos, "per_image", known)
    with pytest.raises(ValueError, match=r"--intrinsics: one camera for photos of 2 sizes"):
        cameras.camera_groups(photos + [_photo("c.jpg", (10, 10))], "auto", known)


# --- the scene directory ---------------------------------------------------------------------------


def test_the_common_layout_is_accepted_and_out_inside_the_photos_refused(tmp_path):
    photos = _photos(tmp_path / "scene" / "images", 10)
    (tmp_path / "scene" / "test_list.txt").write_text("img1.jpg\n")
    (tmp_path / "scene" / "tfds").mkdir()
    claimed = scene_dir.claim(str(tmp_path / "scene"), str(photos))
    assert claimed["inputs"] == ["images"] and claimed["written"] == [] and claimed["previous"] is None
    for out in (photos, photos / "scene"):
        with pytest.raises(ValueError, match="is inside --images"):
            scene_dir.claim(str(out), str(photos))
    with pytest.raises(ValueError, match="which reconstruct writes"):
        scene_dir.claim(str(tmp_path / "scene"), str(tmp_path / "scene" / "sparse" / "photos"))


@pytest.mark.parametrize("foreign", ["sparse", "database.db", "notes.txt", "images"])
def test_an_out_holding_what_reconstruct_did_not_write_is_refused(tmp_path, foreign):
    scene = tmp_path / "scene"
    photos = _photos(tmp_path / "photos", 10)
    path = scene / foreign
    if "." in foreign:
        path.parent.mkdir(parents=True)
        path.write_text("the user's")
    else:
        (path / "0").mkdir(parents=True)
        (path / "0" / "cameras.txt").write_text("the user's")
    with pytest.raises(ValueError, match=rf"holds 1 entries reconstruct did not write \({foreign}\)"):
        scene_dir.claim(str(scene), str(photos))
    with pytest.raises(ValueError, match="is a file"):
        scene_dir.claim(str(photos / "img0.jpg"), str(tmp_path / "other"))


def test_its_own_directory_is_replaced_only_where_it_wrote(tmp_path):
    scene = tmp_path / "scene"
    photos = _photos(scene / "images", 10)
    scene_dir.write_state(str(scene), {"written": ["sparse", "colmap"]})
    for entry in ("sparse", "colmap"):
        (scene / entry).mkdir()
        (scene / entry / "x").write_text("ours")
    before = hashes(photos)
    claimed = scene_dir.claim(str(scene), str(photos))
    assert claimed["written"] == ["colmap", "reconstruct_state.json", "sparse"]
    assert scene_dir.replace(str(scene), ["sparse"], "a test") == ["sparse"]
    assert not (scene / "sparse").exists() and (scene / "colmap" / "x").exists() and hashes(photos) == before
    with pytest.raises(ValueError, match="not an entry it writes"):
        scene_dir.replace(str(scene), ["notes"], "a test")


def test_a_scene_directory_made_before_the_state_file_counts_as_its_own(tmp_path):
    scene = tmp_path / "scene"
    for entry in ("images", "sparse", "colmap"):
        (scene / entry).mkdir(parents=True)
    (scene / "reconstruction_report.json").write_text("{}")
    claimed = scene_dir.claim(str(scene), str(tmp_path / "photos"))
    assert claimed["legacy"] and claimed["written"] == ["colmap", "images", "reconstruction_report.json", "sparse"]
    assert scene_dir.claim(str(scene), str(scene / "images"))["written"] == ["colmap", "reconstruction_report.json",
                                                                           "sparse"]  # its images/ is the input now


# --- the arguments -----------------------------------------------------------------------------------


def test_arguments_are_checked_before_any_file_is_read():
    good = dict(matcher="auto", camera_model="SIMPLE_RADIAL", camera_mode="auto", scale_from=None, scale=None,
                fps=None, max_image_size=1600)
    reconstruction.check_arguments(**good)
    for change, message in ((dict(scale=-2.0), "--scale=-2.0"), (dict(scale=2.0, scale_from=("a", "b", 1.0)), "not both"),
                            (dict(fps=0.0), "--fps=0.0"), (dict(camera_mode="zoom"), "--camera_mode=zoom"),
                            (dict(camera_model="FISHEYE"), "--camera_model=FISHEYE"), (dict(matcher="vocab"), "--matcher"),
                            (dict(max_image_size=0), "--max_image_size")):
        with pytest.raises(ValueError, match=message):
            reconstruction.check_arguments(**{**good, **change})
    with pytest.raises(ValueError, match="'c.jpg' is not a readable photo of --images"):
        reconstruction.check_scale_names(("a.jpg", "c.jpg", 1.0), ["a.jpg", "b.jpg"])
    with pytest.raises(ValueError, match="IMG_A IMG_B METRES"):
        reconstruction.parse_scale_from("a.jpg b.jpg -1")


def test_the_similarity_recovers_a_known_one_and_never_a_reflection():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    source = rng.normal(size=(50, 3))
    rotation = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    target = 2.5 * source @ rotation.T + [1.0, -2.0, 3.0]
    s, r, t = reconstruction.similarity(source, target)
    assert s == pytest.approx(2.5) and np.allclose(r, rotation) and np.allclose(t, [1.0, -2.0, 3.0])
    assert np.linalg.det(reconstruction.similarity(source * [1, 1, -1], source)[1]) == pytest.approx(1.0)


def test_window_pairs_reach_their_neighbours_in_walk_order_within_a_folder():
    names = [f"a/{i:02d}.jpg" for i in range(10)] + ["b/00.jpg"]
    pairs = pairs_lib.window_pairs(["a/05.jpg"], names, 2)
    assert pairs == [("a/03.jpg", "a/05.jpg"), ("a/04.jpg", "a/05.jpg"), ("a/05.jpg", "a/06.jpg"), ("a/05.jpg", "a/07.jpg")]


def test_the_matcher_is_exhaustive_for_few_images_and_sequential_for_many():
    assert reconstruction.choose_matcher(reconstruction.EXHAUSTIVE_MAX) == "exhaustive"
    assert reconstruction.choose_matcher(reconstruction.EXHAUSTIVE_MAX + 1) == "sequential"
    assert reconstruction.choose_matcher(20, "sequential") == "sequential"


def test_sequential_pairs_stay_in_their_sequence_and_reach_back_quadratically():
    names = [f"a/{i:02d}.jpg" for i in range(40)] + ["b/00.jpg", "b/01.jpg"]
    pairs = pairs_lib.sequential_pairs(names, overlap=3)
    assert ("a/00.jpg", "a/03.jpg") in pairs and ("a/00.jpg", "a/04.jpg") in pairs  # 4 = 2^2 > 3
    assert ("a/00.jpg", "a/32.jpg") in pairs and ("a/00.jpg", "a/05.jpg") not in pairs
    assert ("b/00.jpg", "b/01.jpg") in pairs and not any(a[0] != b[0] for a, b in pairs)
    assert len(pairs_lib.exhaustive_pairs(names)) == 42 * 41 // 2
    cross = pairs_lib.cross_pairs(["a/00.jpg", "a/01.jpg"], names)
    assert len(cross) == 41 + 40 and len({tuple(sorted(p)) for p in cross}) == len(cross)


# --- the whole table of bad input, refused before any work ------------------------------------------


def _table(tmp_path):
    """``{case: (reconstruct's keyword arguments, words of the message)}`` over one folder of photos."""
    photos = _photos(tmp_path / "scene" / "images", 12)
    few = _photos(tmp_path / "few", 4)
    broken = _photos(tmp_path / "broken", 12)
    data = (broken / "img2.jpg").read_bytes()
    (broken / "img2.jpg").write_bytes(data[: len(data) // 2])
    mixed = _photos(tmp_path / "mixed", 10)
    Image.fromarray(_picture(32, 32)).save(mixed / "small.jpg")
    user = tmp_path / "user"
    (user / "sparse").mkdir(parents=True)
    (user / "database.db").write_text("the user's")
    (tmp_path / "notes.txt").write_text("not a video")
    base = dict(images_dir=str(photos), out_dir=str(tmp_path / "new_scene"))
    return {
        "out inside the photos": (dict(base, out_dir=str(photos / "out")), "is inside --images"),
        "a user's sparse/ and database.db": (dict(base, out_dir=str(user)), "holds 2 entries reconstruct did not write"),
        "a truncated photo": (dict(base, images_dir=str(broken)), "img2.jpg"),
        "too few photos": (dict(base, images_dir=str(few)), "4 readable images"),
        "--scale_from naming no photo": (dict(base, scale_from=("img0.jpg", "IMG_9.jpg", 2.0)), "'IMG_9.jpg' is not"),
        "--scale=-2": (dict(base, scale=-2.0), "--scale=-2.0"),
        "--scale and --scale_from": (dict(base, scale=2.0, scale_from=("img0.jpg", "img1.jpg", 1.0)), "not both"),
        "--video that is not one": (dict(base, images_dir=None, video=str(tmp_path / "notes.txt")), "not a readable video"),
        "--video missing": (dict(base, images_dir=None, video=str(tmp_path / "walk.mp4")), "no such file"),
        "--fps=0": (dict(base, images_dir=None, video=str(tmp_path / "notes.txt"), fps=0.0), "--fps=0.0"),
        "--images and --video": (dict(base, video=str(tmp_path / "notes.txt")), "exactly one of --images and --video"),
        "--intrinsics of 3 numbers": (dict(base, intrinsics="500 320 240"), "--intrinsics="),
        "--intrinsics with per_image": (dict(base, intrinsics="500 500 32 24", camera_mode="per_image"), "cannot go with"),
        "--camera_mode=single, two sizes": (dict(base, images_dir=str(mixed), camera_mode="single"), "2 sizes"),
        "--camera_model=FISHEYE": (dict(base, camera_model="FISHEYE"), "--camera_model=FISHEYE"),
        "--max_image_size=0": (dict(base, max_image_size=0), "--max_image_size=0"),
    }


def test_every_bad_input_is_refused_in_one_line_before_anything_is_written(tmp_path):
    cases = _table(tmp_path)
    before = hashes(tmp_path)
    for case, (arguments, words) in cases.items():
        images, out = arguments.pop("images_dir"), arguments.pop("out_dir")
        with pytest.raises(ValueError) as refused:
            reconstruction.reconstruct(images, out, **arguments)
        message = str(refused.value)
        assert words in message and "\n" not in message, (case, message)
    assert hashes(tmp_path) == before  # not a file changed, none added
    assert not (tmp_path / "new_scene").exists()


def _synthetic_model(frames=12, seed=3):
    pycolmap = pytest.importorskip("pycolmap")
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_frames_per_rig, options.num_points3D = 1, frames, 50
    return pycolmap.synthesize_dataset(options)


def test_drift_is_zero_for_a_similar_model_and_large_for_a_folded_one():
    import pycolmap

    model = _synthetic_model()
    moved = pycolmap.Reconstruction(model)
    moved.transform(pycolmap.Sim3d(3.0, pycolmap.Rotation3d(np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9])),
                                   np.array([1.0, 2.0, 3.0])))
    assert reconstruction.drift(model, moved) < 1e-6
    folded = pycolmap.Reconstruction(model)
    for image_id in sorted(folded.reg_image_ids())[::2]:  # every other camera moved back along the walk
        image = folded.images[image_id]
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        centre = np.asarray(image.projection_center())
        shifted = pycolmap.Rigid3d(pose.rotation, pose.translation - pose.rotation.matrix() @ (-0.5 * centre))
        folded.frames[image.frame_id].rig_from_world = shifted
    assert reconstruction.drift(model, folded) > reconstruction.JOIN_MAX_DRIFT


def test_a_join_that_moves_the_piece_it_grew_from_is_not_kept(monkeypatch):
    import pycolmap

    from experiments.own_scene import colmap_run

    model = _synthetic_model()
    names = sorted(model.images[i].name for i in model.reg_image_ids())
    piece = pycolmap.Reconstruction(model)
    for image_id in sorted(piece.reg_image_ids())[:4]:
        piece.deregister_frame(piece.images[image_id].frame_id)
    monkeypatch.setattr(colmap_run, "match", lambda *a, **k: {"matched": 7})
    grown = pycolmap.Reconstruction(model)
    grown.transform(pycolmap.Sim3d(2.0, pycolmap.Rotation3d(), np.zeros(3)))  # all images, the same shape
    monkeypatch.setattr(colmap_run, "map_images", lambda *a, **k: ({0: grown}, 0.0))
    pieces, record = reconstruction.join_pieces("db", "root", "work", names, {0: piece}, None, 1)
    assert pieces[0] is grown and record["after"]["registered"] == len(names) and "kept" in record["tried"][0]
    bent = pycolmap.Reconstruction(model)
    for image_id in sorted(bent.reg_image_ids())[4::2]:
        image = bent.images[image_id]
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        bent.frames[image.frame_id].rig_from_world = pycolmap.Rigid3d(pose.rotation, pose.translation + 5.0)
    monkeypatch.setattr(colmap_run, "map_images", lambda *a, **k: ({0: bent}, 0.0))
    rng = np.random.default_rng(0)
    monkeypatch.setattr(pairs_lib, "database_descriptors",
                        lambda database: {n: rng.integers(0, 255, (40, 128)).astype(np.uint8) for n in names})
    pieces, record = reconstruction.join_pieces("db", "root", "work", names, {0: piece}, None, 1)
    assert pieces[0] is piece and record["after"]["registered"] == len(names) - 4
    assert len(record["tried"]) == 3 and all(t.endswith("not kept") for t in record["tried"])
    assert "most similar images" in record["tried"][1]


def test_retrieval_pairs_images_that_share_visual_words():
    rng = np.random.default_rng(1)
    places = rng.normal(0, 60, (4, 8, 128)) + 128  # 4 places, 8 visual patterns each
    descriptors = {}
    for place in range(4):
        for view in range(3):  # three views of each place, in different walks
            noisy = places[place][rng.integers(0, 8, 120)] + rng.normal(0, 3, (120, 128))
            descriptors[f"walk{view}/place{place}.jpg"] = noisy.clip(0, 255).astype(np.uint8)
    vectors = pairs_lib.bag_of_words(descriptors, words=32, sample=2000)
    found = pairs_lib.retrieval_pairs(vectors, ["walk0/place2.jpg"], k=2)
    assert found == [("walk0/place2.jpg", "walk1/place2.jpg"), ("walk0/place2.jpg", "walk2/place2.jpg")]
