"""Refinement on a map of the training images: the regressed pose, a retrieval prior and the mean pose,
each refined (``experiments.refinement``), side by side on one evaluated split.

    python -m benchmarks.refine --workdir=RUN [--workdir=RUN2 ...] --map=MAP_DIR [--tta=5] [--split=test]

``--workdir`` repeated: an ensemble. ``--map``: a map of the run's training split; built first (and
timed) when the folder does not exist yet. The network's poses come from ``experiments.evaluation.pipeline``
(``--tta`` views); the retrieval prior is the training frame nearest in the first run's feature space
(cosine, k = 1); the mean pose is the training frames' mean. Each prior is refined with the run's
``config.refinement`` (``--frames`` / ``--min_inliers`` override). Timed apart: the network's forward
pass (all views and members, per query) and the refinement (features, matching, PnP, per query), both on
this machine's cores. Checked: where a prior is kept, the pose returned is exactly the prior.

Targets (issue 37; the synthetic courtyard's test walks with a run of the loss study's recipe): refined
median at most :data:`TARGETS` ``position_m`` and ``rotation_deg``, at least ``share_refined`` of the
frames refined, at most ``seconds_per_query`` of refinement per query on 2 cores. Printed met or missed;
not asserted (a benchmark, not a test).

``--quick`` (tests/benchmarks/test_quick.py): a smoke run of the same code on
``synthetic_scene/courtyard_small`` in a temporary folder (a tiny network trained :data:`QUICK` steps, a
map of its first frames); its figures are not benchmarks.

Last line: one JSON object with the keys of :data:`KEYS`.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

from configs import default
from datasets import frames
from experiments.evaluation import baselines, pipeline, refined
from experiments.evaluation import retrieval as retrieval_lib
from experiments.inference.run import restore_members
from experiments.refinement import mapping
from experiments.refinement import refine as refine_lib
from experiments.training import loop

TARGETS = {"position_m": 0.05, "rotation_deg": 0.2, "share_refined": 0.9, "seconds_per_query": 0.5}
PRIORS = ("regressed", "retrieval", "mean_pose")
PRIOR_FIGURES = ("median_position_m", "median_rotation_deg", "refined_median_position_m", "refined_median_rotation_deg",
                 "share_refined", "refined_p95_position_m", "refine_seconds_per_query")
KEYS = tuple(f"{p}_{k}" for p in PRIORS for k in PRIOR_FIGURES) + (
    "network_seconds_per_query", "kept_exactly_prior", "frames", "map_frames", "map_points", "map_build_s",
    "dataset", "split", "tta", "members", "targets_met")
# --quick: a tiny network (tests' sizes) on the small courtyard, a map of its first training frames.
QUICK = {"dataset": "synthetic_scene/courtyard_small", "steps": 4, "map_frames": 60, "test_frames": 8}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", action="append", help="A trained run (repeatable: an ensemble).")
    parser.add_argument("--map", help="Map directory (built first when it does not exist).")
    parser.add_argument("--tta", type=int, default=1, help="Test-time views of the network's poses.")
    parser.add_argument("--split", default="test", choices=("test", "validation"))
    parser.add_argument("--dataset", default=None, help="Evaluate on this dataset instead (same training split).")
    parser.add_argument("--frames", type=int, default=None, help="Map frames per query (config.refinement.frames).")
    parser.add_argument("--min_inliers", type=int, default=None, help="config.refinement.min_inliers instead.")
    parser.add_argument("--priors", default=",".join(PRIORS), help="Comma-separated priors to refine (of "
                        f"{', '.join(PRIORS)}; the others' figures are null).")
    parser.add_argument("--quick", action="store_true", help="Smoke run in a temporary folder (not benchmark figures).")
    return parser


def _errors(position, quaternion, gt_position, gt_orientation) -> tuple[float, float, float]:
    """Median standard errors (m, deg) and the 95th percentile position error (m) of poses ``(N, 3)``,
    ``(N, 4)`` against the truth."""
    done = refined.errors({"position": position, "quaternion": quaternion}, gt_position, gt_orientation)
    return (float(np.median(done["position_error_m"])), float(np.median(done["rotation_error_deg"])),
            float(np.percentile(done["position_error_m"], 95)))


def retrieval_prior(run, found: pipeline.Estimates) -> tuple[np.ndarray, np.ndarray]:
    """The pose of the training frame nearest to each evaluated frame in ``run``'s feature space (k = 1)."""
    poses = {}

    def keep(name, motors, position, quaternion):
        poses[name] = (position, quaternion)
        return {}

    test = {"position": found.poses.gt_position, "features": pipeline.split_features(run, found.batches)}
    retrieval_lib.evaluate_retrieval(run.config, run.state, run.normalization, run.mesh, test, (1,), keep)
    return poses["retrieval_k1"]


def mean_pose_prior(config, count: int) -> tuple[np.ndarray, np.ndarray]:
    train = frames.select_frames(config, "train", all_sequences=True)  # as evaluate's mean-pose baseline
    t, q = baselines.mean_pose(train.position, train.orientation)
    return np.tile(t, (count, 1)), np.tile(q, (count, 1))


def measure(workdirs: list[str], map_dir: str, *, tta: int, split: str, dataset: str | None = None,
            frames_per_query: int | None = None, min_inliers: int | None = None, priors=PRIORS) -> dict:
    """The benchmark's figures (:data:`KEYS`) for runs ``workdirs`` and the map ``map_dir``; the priors not
    in ``priors`` get None."""
    unknown = set(priors) - set(PRIORS)
    if unknown or not priors:
        raise SystemExit(f"--priors: expected some of {PRIORS}, got {sorted(priors)}")
    build_s = None
    if not os.path.exists(map_dir):
        t0 = time.perf_counter()
        mapping.build_map_for_run(workdirs[0], map_dir)
        build_s = time.perf_counter() - t0
    map_ = refine_lib.load(map_dir)
    runs = restore_members(workdirs, "latest")
    if dataset:
        for r in runs:
            r.config.dataset = dataset
    config = runs[0].config
    settings = refine_lib.Settings.of(config.refinement, frames_per_query, min_inliers)
    found = pipeline.estimates(runs, split, tta, 0)
    gt = (found.poses.gt_position, found.poses.gt_orientation)
    count = len(gt[0])
    make = {"regressed": lambda: (found.poses.position, found.poses.orientation),
            "retrieval": lambda: retrieval_prior(runs[0], found), "mean_pose": lambda: mean_pose_prior(config, count)}
    out = {"network_seconds_per_query": found.seconds / max(count, 1), "kept_exactly_prior": True}
    out.update({key: None for key in KEYS if key.split("_")[0] in ("regressed", "retrieval", "mean")})
    for name in PRIORS:
        if name not in priors:
            continue
        position, quaternion = make[name]()
        done = refined.refine_split(config, split, found.pred["image_path"], position, quaternion, map_, settings)
        kept = ~done["refined"]
        out["kept_exactly_prior"] &= bool(np.array_equal(done["position"][kept], np.asarray(position)[kept])
                                          and np.array_equal(done["quaternion"][kept], np.asarray(quaternion)[kept]))
        prior_errors = _errors(position, quaternion, *gt)
        refined_errors = _errors(done["position"], done["quaternion"], *gt)
        out.update({f"{name}_median_position_m": prior_errors[0], f"{name}_median_rotation_deg": prior_errors[1],
                    f"{name}_refined_median_position_m": refined_errors[0],
                    f"{name}_refined_median_rotation_deg": refined_errors[1],
                    f"{name}_refined_p95_position_m": refined_errors[2],
                    f"{name}_share_refined": float(np.mean(done["refined"])),
                    f"{name}_refine_seconds_per_query": float(np.mean(done["seconds"]))})
    out.update(frames=count, map_frames=map_.num_frames, map_points=map_.num_points,
               map_build_s=build_s if build_s is not None else map_.report.get("seconds"), dataset=str(config.dataset),
               split=split, tta=int(tta), members=len(runs))
    out["targets_met"] = None if "regressed" not in priors else {
        "position_m": out["regressed_refined_median_position_m"] <= TARGETS["position_m"],
        "rotation_deg": out["regressed_refined_median_rotation_deg"] <= TARGETS["rotation_deg"],
        "share_refined": out["regressed_share_refined"] >= TARGETS["share_refined"],
        "seconds_per_query": out["regressed_refine_seconds_per_query"] <= TARGETS["seconds_per_query"],
    }
    return out


def quick_run(root: str) -> tuple[list[str], str]:
    """A tiny trained run and the folder of its map (not built yet) under ``root``, for ``--quick``."""
    config = default.get_config()
    config.dataset = QUICK["dataset"]
    config.data_dir = os.path.join(root, "tfds")
    config.lam = 10.0
    config.position_normalization = "center"
    config.image_size, config.model.width, config.model.head = 75, 0.1, "pooled"
    config.model.pretrained_weights = ""
    config.batch_size = config.eval_batch_size = 8
    config.num_train_steps, config.num_workers, config.progress_bar = QUICK["steps"], 0, False
    config.validation_mode, config.validation_sequences = "sequences", ("train_01",)
    config.max_train_frames, config.max_test_frames = QUICK["map_frames"], QUICK["test_frames"]
    config.disable_most_optimizations = True
    workdir = os.path.join(root, "run")
    loop.train_and_evaluate(config, workdir)
    return [workdir], os.path.join(root, "map")


def report(out: dict) -> None:
    """Prints the side-by-side table, the ratios and the targets."""
    print(f"{out['dataset']} {out['split']}: {out['frames']} frames; map {out['map_frames']} frames, "
          f"{out['map_points']} points; network {out['network_seconds_per_query']:.3f} s per query "
          f"({out['members']} run(s), tta {out['tta']})")
    for name in (p for p in PRIORS if out[f"{p}_share_refined"] is not None):
        before = (out[f"{name}_median_position_m"], out[f"{name}_median_rotation_deg"])
        after = (out[f"{name}_refined_median_position_m"], out[f"{name}_refined_median_rotation_deg"])
        print(f"  {name:10s} prior {before[0]:7.3f} m {before[1]:6.2f} deg -> refined {after[0]:7.3f} m "
              f"{after[1]:6.2f} deg ({100 * out[f'{name}_share_refined']:.0f}% refined, "
              f"{out[f'{name}_refine_seconds_per_query']:.3f} s per query; position ratio "
              f"{after[0] / max(before[0], 1e-12):.3f})")
    for key, met in (out["targets_met"] or {}).items():
        print(f"  target {key} {TARGETS[key]}: {'met' if met else 'MISSED'}")


def main(argv=None) -> None:
    args = _parser().parse_args(argv)
    if args.quick:
        with tempfile.TemporaryDirectory(prefix="refine_bench_") as root:
            workdirs, map_dir = quick_run(root)
            out = measure(workdirs, map_dir, tta=1, split="test", frames_per_query=args.frames,
                          min_inliers=args.min_inliers)
    else:
        if not args.workdir or not args.map:
            raise SystemExit("--workdir and --map are needed (or --quick)")
        out = measure(args.workdir, os.path.abspath(args.map), tta=args.tta, split=args.split, dataset=args.dataset,
                      frames_per_query=args.frames, min_inliers=args.min_inliers, priors=args.priors.split(","))
    report(out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
