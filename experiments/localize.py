"""``python -m experiments.localize --workdir=DIR [--workdir=DIR2 ...] --images=GLOB [--images=...] --out=poses.csv``.

Camera poses of photos from a trained run: each image is prepared exactly as the evaluation prepares a
stored test frame of the run's dataset (``experiments.inference.run``), the network runs jitted in batches
(the last padded), and one CSV row per image is written, in the order of the ``--images`` arguments
(glob matches sorted). ``--format=poses`` (default): ``image_path, x, y, z, qw, qx, qy, qz``: camera centre
(world, metres) and camera-to-world quaternion; ``--motors`` adds the network's 8 motor coefficients
(training target space). ``--format=cambridge``: the layout of Cambridge Landmarks' ``dataset_*.txt``
(3 header lines, then ``path X Y Z W P Q R`` with the world-to-camera quaternion), to compare with the
dataset's own files. ``--tta=K`` averages K test-time views, ``--sequence_smoothing=W`` smooths the
motors of consecutive images (one walk, in the given order) over W frames. ``--skip_unreadable`` logs and
counts unreadable files instead of stopping at the first.

Uncertainty (docs/uncertainty.md): with an estimator on (several ``--workdir``, an ensemble; ``--tta=K``
with K > 1; or a run with a learned variance) the poses CSV gets ``position_sigma_m`` and
``rotation_sigma_deg`` columns (predicted RMS errors, metres and degrees); ``--max_position_sigma`` /
``--max_rotation_sigma`` add an ``untrusted`` column, 1 for a pose over either threshold. The bounds
calibrated on the run's validation split (``position_bound_68_m``, ``position_bound_95_m``,
``rotation_bound_68_deg``, ``rotation_bound_95_deg``) are written too: read from the run's
``calibration.json`` (the map's for refined poses), fitted there first when the dataset is prepared on this
machine.

Refinement (docs/refinement.md): ``--refine=MAP_DIR`` (a map of ``experiments.build_map``) refines each
regressed pose on the map (``--refine_frames=K`` map frames nearest to it, ``--refine_min_inliers``;
``--intrinsics=fx,fy,cx,cy`` of the photos, default the map's camera of their prepared size) and adds the
columns ``refined`` (1 where the refined pose is written, 0 where the regressed one is kept) and
``inliers``.
"""

from __future__ import annotations


from absl import app, flags

from experiments.core import cli
from experiments.evaluation import pipeline
from experiments.inference import pose_files
from experiments.inference import run as run_lib
from experiments.refinement import refine as refine_lib

_RUN = cli.define_prediction_flags("Directory of an experiments.train run (repeatable: an ensemble of runs of "
                                   "one config, with its spread as the uncertainty).")
_IMAGES = flags.DEFINE_multi_string("images", None, "Image file, directory or glob (repeatable; '**' recurses).")
_OUT = flags.DEFINE_string("out", None, "Output CSV file.")
_BATCH = flags.DEFINE_integer("batch_size", 32, "Images per jitted call.")
_FORMAT = flags.DEFINE_enum("format", "poses", ["poses", "cambridge"], "Output layout (see the module docstring).")
_MOTORS = flags.DEFINE_bool("motors", False, "Add the 8 raw motor coefficients (format=poses only).")
_SKIP = flags.DEFINE_bool("skip_unreadable", False, "Log and count unreadable images instead of stopping.")
_MAX_POSITION = flags.DEFINE_float("max_position_sigma", None, "Mark poses whose position_sigma_m exceeds this "
                                   "(metres) as untrusted (needs an uncertainty estimator).")
_INTRINSICS = flags.DEFINE_list("intrinsics", None, "fx,fy,cx,cy of the photos as given (pixels; the centre of the "
                                "top-left pixel is 0,0) for --refine; default: the map's camera of the prepared "
                                "photo's size.")
_MAX_ROTATION = flags.DEFINE_float("max_rotation_sigma", None, "Mark poses whose rotation_sigma_deg exceeds this "
                                   "(degrees) as untrusted (needs an uncertainty estimator).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    images = pose_files.expand_images(_IMAGES.value)
    run = run_lib.load_run(list(_RUN.workdir.value), _RUN.checkpoint.value, _BATCH.value)
    options = dict(fmt=_FORMAT.value, motors=_MOTORS.value, tta=_RUN.tta.value,
                   sequence_smoothing=_RUN.sequence_smoothing.value, max_position=_MAX_POSITION.value,
                   max_rotation=_MAX_ROTATION.value)
    try:
        pose_files.output_options(run, **options)
        intrinsics = pose_files.parse_intrinsics(_INTRINSICS.value)
        map_ = refine_lib.load(_RUN.refine.value) if _RUN.refine.value else None
        settings = refine_lib.Settings.of(run.config.refinement, _RUN.refine_frames.value,
                                          _RUN.refine_min_inliers.value) if map_ else None
        calibrations = pipeline.localizer_calibrations(run, _RUN.tta.value, _RUN.sequence_smoothing.value, map_,
                                                       settings)
        done = pose_files.localize_to_file(run, images, _OUT.value, skip_unreadable=_SKIP.value, refine=_RUN.refine.value,
                                           intrinsics=intrinsics, refine_frames=_RUN.refine_frames.value,
                                           refine_min_inliers=_RUN.refine_min_inliers.value,
                                           calibrations=calibrations, **options)
    except ValueError as err:
        raise app.UsageError(str(err)) from None
    if done["untrusted"] is not None:
        print(f"{done['untrusted']} of {done['poses']} poses marked untrusted")
    if "refined" in done:
        print(f"{done['refined']} of {done['poses']} poses refined on {_RUN.refine.value} (the others regressed)")
    uncertain = f", uncertainty: {done['estimator']}" if done["estimator"] else ""
    print(f"{done['poses']} poses ({run.description}{uncertain}) -> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir", "images", "out"])
    app.run(main)
