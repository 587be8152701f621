"""``python -m experiments.demo [--workdir=runs/demo]``: the whole method on the CPU, no download.

Builds ``synthetic_scene/courtyard`` (if needed), trains CGA-PoseNet with ``configs/synthetic.py``
(resuming if the workdir holds a run), evaluates ``config.eval_checkpoint`` on the test walks, prints
the results table, the comparison with the mean-pose baseline and where the figures are. Exits with
status 1 if the standard median errors do not beat the baseline by ``--min_position_ratio`` (position)
and ``--min_rotation_ratio`` (rotation).
"""

from __future__ import annotations

import os
import sys
import time

import ml_collections
from absl import app, flags, logging

from experiments.core import cli
from experiments.evaluation import pipeline
from experiments.training import loop

_CONFIG = cli.define_config_file(
    "config", os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "synthetic.py"),
    "Demo config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/demo", "Directory for the demo's run and results.")
_MIN_POSITION_RATIO = flags.DEFINE_float("min_position_ratio", 5.0, "Required baseline/ours median position ratio.")
_MIN_ROTATION_RATIO = flags.DEFINE_float("min_rotation_ratio", 3.0, "Required baseline/ours median rotation ratio.")


def bar(results: dict, min_position_ratio: float, min_rotation_ratio: float) -> tuple[bool, float, float]:
    """``(met, position ratio, rotation ratio)``: the mean-pose baseline's standard median errors over ours,
    and whether both reach their minimum."""
    ours, base = results["standard"], results["mean_pose_baseline"]
    pos_ratio = base["median_position_m"] / max(ours["median_position_m"], 1e-12)
    rot_ratio = base["median_rotation_deg"] / max(ours["median_rotation_deg"], 1e-12)
    return pos_ratio >= min_position_ratio and rot_ratio >= min_rotation_ratio, pos_ratio, rot_ratio


def run(config: ml_collections.ConfigDict, workdir: str, min_position_ratio: float, min_rotation_ratio: float) -> int:
    """Trains and evaluates the demo in ``workdir``, prints the report; returns the exit status (0: the
    bar is met). Unset ``data_dir`` and ``compilation_cache_dir`` go inside ``workdir``."""
    config = ml_collections.ConfigDict(config.to_dict())
    if not config.data_dir:  # the rendered scene lives next to the run
        config.data_dir = os.path.join(os.path.abspath(workdir), "tfds")
    if not config.compilation_cache_dir:  # a rerun of the demo then skips compilation
        config.compilation_cache_dir = os.path.join(os.path.abspath(workdir), "xla_cache")
    t0 = time.perf_counter()
    loop.train_and_evaluate(config, workdir)
    t1 = time.perf_counter()
    results = pipeline.evaluate(workdir)
    t2 = time.perf_counter()
    ours, base = results["standard"], results["mean_pose_baseline"]
    ok, pos_ratio, rot_ratio = bar(results, min_position_ratio, min_rotation_ratio)
    print()
    print(results["table_markdown"])
    print(f"standard median errors: CGA-PoseNet {ours['median_position_m']:.3f} m, {ours['median_rotation_deg']:.2f} deg;"
          f" mean-pose baseline {base['median_position_m']:.3f} m, {base['median_rotation_deg']:.2f} deg")
    print(f"baseline / ours: position {pos_ratio:.1f}x (need >= {min_position_ratio:g}x), "
          f"rotation {rot_ratio:.1f}x (need >= {min_rotation_ratio:g}x)")
    print(f"test frames: {results['num_test_frames']}; checkpoint step {results['checkpoint_step']}; "
          f"training {t1 - t0:.0f} s, evaluation {t2 - t1:.0f} s")
    print(f"results: {os.path.join(workdir, 'results.json')}, per-frame: {os.path.join(workdir, 'predictions.csv')}")
    print(f"figures: {os.path.join(workdir, pipeline.FIGURES_DIR)}/  (TensorBoard: tensorboard --logdir {workdir})")
    print("demo bar: " + ("PASSED" if ok else "NOT MET"))
    logging.info("demo finished in %.0f s", t2 - t0)
    return 0 if ok else 1


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    sys.exit(run(_CONFIG.value, _WORKDIR.value, _MIN_POSITION_RATIO.value, _MIN_ROTATION_RATIO.value))


if __name__ == "__main__":
    app.run(main)
