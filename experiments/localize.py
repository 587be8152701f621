"""``python -m experiments.localize --workdir=DIR [--workdir=DIR2 ...] --images=GLOB [--images=...] --out=poses.csv``.

Camera poses of photos from a trained run: each image is prepared exactly as the evaluation prepares a
stored test frame of the run's dataset (``experiments.inference.localizer``), the network runs jitted in batches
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
``--max_rotation_sigma`` add an ``untrusted`` column, 1 for a pose over either threshold.
"""

from __future__ import annotations

import os

from absl import app, flags, logging

from experiments.inference import estimate
from experiments.inference import run as run_lib
from experiments.inference import pose_files

_WORKDIR = flags.DEFINE_multi_string("workdir", None, "Directory of an experiments.train run (repeatable: an "
                                     "ensemble of runs of one config, with its spread as the uncertainty).")
_IMAGES = flags.DEFINE_multi_string("images", None, "Image file, directory or glob (repeatable; '**' recurses).")
_OUT = flags.DEFINE_string("out", None, "Output CSV file.")
_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "best | latest | STEP (default: config.eval_checkpoint).")
_BATCH = flags.DEFINE_integer("batch_size", 32, "Images per jitted call.")
_FORMAT = flags.DEFINE_enum("format", "poses", ["poses", "cambridge"], "Output layout (see the module docstring).")
_MOTORS = flags.DEFINE_bool("motors", False, "Add the 8 raw motor coefficients (format=poses only).")
_TTA = flags.DEFINE_integer("tta", 1, "Test-time views averaged on the motor manifold (1 = off).")
_SMOOTHING = flags.DEFINE_integer("sequence_smoothing", 0, "Window (frames) of the sequence smoother (0 = off).")
_SKIP = flags.DEFINE_bool("skip_unreadable", False, "Log and count unreadable images instead of stopping.")
_MAX_POSITION = flags.DEFINE_float("max_position_sigma", None, "Mark poses whose position_sigma_m exceeds this "
                                   "(metres) as untrusted (needs an uncertainty estimator).")
_MAX_ROTATION = flags.DEFINE_float("max_rotation_sigma", None, "Mark poses whose rotation_sigma_deg exceeds this "
                                   "(degrees) as untrusted (needs an uncertainty estimator).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    thresholds = _MAX_POSITION.value is not None or _MAX_ROTATION.value is not None
    if _FORMAT.value == "cambridge" and (_MOTORS.value or thresholds):
        raise app.UsageError("--motors and --max_*_sigma add columns, which the Cambridge layout does not have: "
                             "use --format=poses")
    images = pose_files.expand_images(_IMAGES.value)
    run = run_lib.load_run(list(_WORKDIR.value), _CHECKPOINT.value, _BATCH.value)
    estimator = run.estimator(_TTA.value)
    if thresholds and (estimator is None or _SMOOTHING.value > 1):
        raise app.UsageError("--max_position_sigma / --max_rotation_sigma need an uncertainty estimator on "
                             "(several --workdir, --tta > 1 or a run with a learned variance) and no "
                             "--sequence_smoothing")
    with_sigmas = estimator is not None and _FORMAT.value == "poses"
    if with_sigmas and _SMOOTHING.value > 1:
        logging.warning("--sequence_smoothing=%d: smoothed poses have no uncertainty estimator, so the %s "
                        "columns are not written", _SMOOTHING.value, " and ".join(estimate.SIGMAS))
        with_sigmas = False
    out = run.localize_files(images, _TTA.value, _SMOOTHING.value, skip_unreadable=_SKIP.value, progress=True,
                             uncertainty=with_sigmas)
    images, positions, quaternions, motors = out[:4]
    os.makedirs(os.path.dirname(os.path.abspath(_OUT.value)), exist_ok=True)
    if _FORMAT.value == "cambridge":
        pose_files.write_cambridge(_OUT.value, images, positions, quaternions)
    else:
        sigmas = out[4] if with_sigmas else None
        marks = pose_files.untrusted(sigmas, _MAX_POSITION.value, _MAX_ROTATION.value) if thresholds else None
        pose_files.write_poses(_OUT.value, images, positions, quaternions, motors if _MOTORS.value else None,
                               sigmas, marks)
        if marks is not None:
            print(f"{int(marks.sum())} of {len(images)} poses marked untrusted")
    uncertain = f", uncertainty: {estimator}" if with_sigmas else ""
    print(f"{len(images)} poses ({run.description}{uncertain}) -> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir", "images", "out"])
    app.run(main)
