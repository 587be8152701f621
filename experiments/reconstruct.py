"""``python -m experiments.reconstruct --images=DIR --out=SCENE_DIR`` (or ``--video=FILE --fps=N``).

Runs COLMAP (``pycolmap``: SIFT, matching, incremental mapping) on a folder of photos or a video's frames
and writes the scene directory the ``colmap_scene`` builder reads (``experiments.reconstruction``), with
``reconstruction_report.json`` and the same in words on the terminal. ``--scale_from="IMG_A IMG_B METRES"``
or ``--scale=S`` makes the model metric. Needs ``pip install -e '.[colmap]'``.
"""

from __future__ import annotations

import os
import sys

from absl import app, flags

from experiments import reconstruction

_IMAGES = flags.DEFINE_string("images", None, "Folder of photos (sub-folders are sequences).")
_VIDEO = flags.DEFINE_string("video", None, "A video to take frames from instead of --images.")
_FPS = flags.DEFINE_float("fps", 2.0, "Frames a second taken from --video.")
_OUT = flags.DEFINE_string("out", None, "The scene directory to write.")
_MATCHER = flags.DEFINE_enum("matcher", "auto", list(reconstruction.MATCHERS),
                             f"auto: exhaustive up to {reconstruction.EXHAUSTIVE_MAX} images, sequential above.")
_CAMERA = flags.DEFINE_enum("camera_model", "SIMPLE_RADIAL", list(reconstruction.CAMERA_MODELS),
                            "One camera shared by all images; non-pinhole models are undistorted at the end.")
_SCALE_FROM = flags.DEFINE_string("scale_from", None, "'IMG_A IMG_B METRES': two images' camera centres are "
                                  "METRES apart (names as in --images).")
_SCALE = flags.DEFINE_float("scale", None, "Multiply the model's coordinates by this (model units -> metres).")
_MAX_SIZE = flags.DEFINE_integer("max_image_size", 1600, "Images are shrunk to this longer side for SIFT.")
_TRI_ANGLE = flags.DEFINE_float("min_tri_angle", reconstruction.MIN_TRI_ANGLE_DEG, "Smallest triangulation angle "
                                "(degrees) a 3D point is made and kept with (COLMAP's default is 1.5).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    if bool(_IMAGES.value) == bool(_VIDEO.value):
        raise app.UsageError("give exactly one of --images and --video")
    try:
        images = _IMAGES.value
        if _VIDEO.value:
            images = os.path.join(_OUT.value, "video_frames")
            reconstruction.extract_video_frames(_VIDEO.value, _FPS.value, images)
        report = reconstruction.reconstruct(
            images, _OUT.value, matcher=_MATCHER.value, camera_model=_CAMERA.value,
            scale_from=reconstruction.parse_scale_from(_SCALE_FROM.value), scale=_SCALE.value,
            max_image_size=_MAX_SIZE.value, min_tri_angle=_TRI_ANGLE.value)
    except (ValueError, ImportError) as err:
        print(f"experiments.reconstruct: {err}", file=sys.stderr)
        sys.exit(2)
    print(reconstruction.describe(report, _OUT.value))


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
