"""``python -m experiments.reconstruct --images=DIR --out=SCENE_DIR`` (or ``--video=FILE --fps=N``).

Runs COLMAP (``pycolmap``) on a folder of photos or a video's frames and writes the scene directory the
``colmap_scene`` builder reads (``experiments.own_scene.reconstruction``), with
``reconstruction_report.json`` and the same in words on the terminal; COLMAP's own log goes to
``SCENE_DIR/colmap.log``. Every argument and photo is checked before COLMAP starts; a bad one is named in
one line and the exit status is 2. The photos are only read. ``--scale_from="IMG_A IMG_B METRES"`` or
``--scale=S`` makes the model metric. Needs ``pip install -e '.[colmap]'``. docs/own_scene.md says more.
"""

from __future__ import annotations

import sys

from absl import app, flags, logging

from experiments.own_scene import cameras, reconstruction, report

_IMAGES = flags.DEFINE_string("images", None, "Folder of photos (sub-folders are sequences); only read.")
_VIDEO = flags.DEFINE_string("video", None, "A video to take frames from instead of --images.")
_FPS = flags.DEFINE_float("fps", 2.0, "Frames a second taken from --video.")
_OUT = flags.DEFINE_string("out", None, "The scene directory to write: new, or one reconstruct made (it may hold "
                           "the --images folder).")
_MATCHER = flags.DEFINE_enum("matcher", "auto", list(reconstruction.MATCHERS),
                             f"auto: exhaustive up to {reconstruction.EXHAUSTIVE_MAX} images, sequential above.")
_CAMERA = flags.DEFINE_enum("camera_model", "SIMPLE_RADIAL", list(reconstruction.CAMERA_MODELS),
                            "COLMAP's camera model; non-pinhole models are undistorted at the end.")
_CAMERA_MODE = flags.DEFINE_enum("camera_mode", "auto", list(cameras.CAMERA_MODES),
                                 "Which photos share a camera (auto: by EXIF device, focal and size; without EXIF "
                                 "by folder and size).")
_INTRINSICS = flags.DEFINE_string("intrinsics", None, "A known calibration 'fx fy cx cy [k1 k2 p1 p2]' in pixels of "
                                  "the upright photo: one camera, held fixed.")
_SCALE_FROM = flags.DEFINE_string("scale_from", None, "'IMG_A IMG_B METRES': two images' camera centres are "
                                  "METRES apart (names as in --images).")
_SCALE = flags.DEFINE_float("scale", None, "Multiply the model's coordinates by this (model units -> metres).")
_MAX_SIZE = flags.DEFINE_integer("max_image_size", 1600, "Images are shrunk to this longer side for SIFT.")
_TRI_ANGLE = flags.DEFINE_float("min_tri_angle", reconstruction.MIN_TRI_ANGLE_DEG, "Smallest triangulation angle "
                                "(degrees) a 3D point is made and kept with (COLMAP's default is 1.5).")
_SKIP = flags.DEFINE_bool("skip_unreadable", False, "Leave unreadable photos out (listed in the report) instead "
                          "of refusing the folder.")
_THREADS = flags.DEFINE_integer("num_threads", -1, "COLMAP's threads (-1: every core; 1: the same photos give the "
                                "same model).")
_VERBOSE = flags.DEFINE_bool("verbose", False, "Show COLMAP's own log on the terminal (else SCENE_DIR/colmap.log).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    if not _VERBOSE.value:
        logging.set_verbosity(logging.WARNING)  # the stages and the report are printed; the rest is in colmap.log
    try:
        result = reconstruction.reconstruct(
            _IMAGES.value, _OUT.value, video=_VIDEO.value, fps=_FPS.value, matcher=_MATCHER.value,
            camera_model=_CAMERA.value, camera_mode=_CAMERA_MODE.value, intrinsics=_INTRINSICS.value,
            scale_from=reconstruction.parse_scale_from(_SCALE_FROM.value), scale=_SCALE.value,
            max_image_size=_MAX_SIZE.value, num_threads=_THREADS.value, min_tri_angle=_TRI_ANGLE.value,
            skip_unreadable=_SKIP.value, verbose=_VERBOSE.value)
    except (ValueError, ImportError) as err:
        print(f"experiments.reconstruct: {err}", file=sys.stderr)
        sys.exit(2)
    print(report.describe(result, _OUT.value))


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
