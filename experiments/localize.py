"""``python -m experiments.localize --workdir=DIR --images=GLOB [--images=...] --out=poses.csv``.

Camera poses of photos from a trained run: each image is prepared exactly as the evaluation prepares a
stored test frame of the run's dataset (``experiments.inference``), the network runs jitted in batches
(the last padded), and one CSV row per image is written, in the order of the ``--images`` arguments
(glob matches sorted). ``--format=poses`` (default): ``image_path, x, y, z, qw, qx, qy, qz``: camera centre
(world, metres) and camera-to-world quaternion; ``--motors`` adds the network's 8 motor coefficients
(training target space). ``--format=cambridge``: the layout of Cambridge Landmarks' ``dataset_*.txt``
(3 header lines, then ``path X Y Z W P Q R`` with the world-to-camera quaternion), to compare with the
dataset's own files. ``--tta=K`` averages K test-time views, ``--sequence_smoothing=W`` smooths the
motors of consecutive images (one walk, in the given order) over W frames. ``--skip_unreadable`` logs and
counts unreadable files instead of stopping at the first.
"""

from __future__ import annotations

import os

from absl import app, flags

from experiments import inference

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of an experiments.train run.")
_IMAGES = flags.DEFINE_multi_string("images", None, "Image file, directory or glob (repeatable; '**' recurses).")
_OUT = flags.DEFINE_string("out", None, "Output CSV file.")
_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "best | latest | STEP (default: config.eval_checkpoint).")
_BATCH = flags.DEFINE_integer("batch_size", 32, "Images per jitted call.")
_FORMAT = flags.DEFINE_enum("format", "poses", ["poses", "cambridge"], "Output layout (see the module docstring).")
_MOTORS = flags.DEFINE_bool("motors", False, "Add the 8 raw motor coefficients (format=poses only).")
_TTA = flags.DEFINE_integer("tta", 1, "Test-time views averaged on the motor manifold (1 = off).")
_SMOOTHING = flags.DEFINE_integer("sequence_smoothing", 0, "Window (frames) of the sequence smoother (0 = off).")
_SKIP = flags.DEFINE_bool("skip_unreadable", False, "Log and count unreadable images instead of stopping.")

def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    if _FORMAT.value == "cambridge" and _MOTORS.value:
        raise app.UsageError("--motors adds columns, which the Cambridge layout does not have: use --format=poses")
    images = inference.expand_images(_IMAGES.value)
    run = inference.load_run(_WORKDIR.value, _CHECKPOINT.value, _BATCH.value)
    images, positions, quaternions, motors = run.localize_files(
        images, _TTA.value, _SMOOTHING.value, skip_unreadable=_SKIP.value, progress=True)
    os.makedirs(os.path.dirname(os.path.abspath(_OUT.value)), exist_ok=True)
    if _FORMAT.value == "cambridge":
        inference.write_cambridge(_OUT.value, images, positions, quaternions)
    else:
        inference.write_poses(_OUT.value, images, positions, quaternions, motors if _MOTORS.value else None)
    print(f"{len(images)} poses ({run.checkpoint} checkpoint, step {run.step}) -> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir", "images", "out"])
    app.run(main)
