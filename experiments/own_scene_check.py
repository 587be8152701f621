"""``python -m experiments.own_scene_check --out=DIR [--captures=lane2,lane5_back,...]`` (or one capture of
``--frames=300 --walks=2 --density=3 --upscale=1``): the "your own scene" path measured against ground
truth, without a download.

Renders each capture (the named ones of ``experiments.own_scene.check.CAPTURES``: rendered courtyard walks
of several kinds; without ``--captures``, the one the other flags describe, ``custom``) as if they were a
user's photos (``DIR/<capture>/photos``), reconstructs them
(``DIR/<capture>/scene``), aligns the recovered camera centres to the renderer's and writes
``DIR/<capture>/check.json`` and ``DIR/summary.json``: registered share, pieces before and after joining,
median position error (m and share of the walk's extent), median rotation error, times. Then
``colmap_scene`` can be built from any ``DIR/<capture>/scene`` and trained like any scene.
"""

from __future__ import annotations

import json
import os

from absl import app, flags

from experiments.own_scene import check, reconstruction

_OUT = flags.DEFINE_string("out", None, "Directory for the photos, the scenes and the checks.")
_CAPTURES = flags.DEFINE_list("captures", [], f"Named captures to render and reconstruct ({', '.join(check.CAPTURES)}); "
                              "none: the one of --frames, --walks, --density, --upscale.")
_FRAMES = flags.DEFINE_integer("frames", 300, "Frames rendered in all (a custom capture).")
_WALKS = flags.DEFINE_integer("walks", 2, "Training walks they come from (1: lane 2 one way; 2: and back).")
_DENSITY = flags.DEFINE_float("density", 3.0, "Frames this many times as dense along a walk as the dataset's.")
_UPSCALE = flags.DEFINE_integer("upscale", 1, "Render at this multiple of the dataset's 455x256 (photos are larger).")
_CAMERA = flags.DEFINE_enum("camera_model", "PINHOLE", list(reconstruction.CAMERA_MODELS), "Camera to estimate.")
_MATCHER = flags.DEFINE_enum("matcher", "auto", list(reconstruction.MATCHERS), "Matcher (see experiments.reconstruct).")
_METRIC = flags.DEFINE_bool("scale_from_truth", False, "Make the model metric with --scale_from on the first and "
                             "last photo and their true distance, as a user with one measured distance would.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    unknown = sorted(set(_CAPTURES.value) - set(check.CAPTURES))
    if unknown:
        raise app.UsageError(f"--captures: unknown {unknown} (known: {', '.join(check.CAPTURES)})")
    if not 1 <= _WALKS.value <= 2:
        raise app.UsageError(f"--walks={_WALKS.value}: 1 (lane 2 one way) or 2 (and back)")
    captures = {name: check.CAPTURES[name] for name in _CAPTURES.value} or {
        "custom": check.Capture(("train_02", "train_12")[:_WALKS.value], _FRAMES.value, _DENSITY.value,
                                upscale=_UPSCALE.value)}
    summary = {}
    for name, capture in captures.items():
        result = check.check(os.path.join(_OUT.value, name), capture, _CAMERA.value, _MATCHER.value, _METRIC.value)
        joining = result["report"]["joining"]
        summary[name] = {k: result[k] for k in ("frames", "registered", "registered_share", "median_position_error_m",
                                                "median_position_error_fraction", "median_rotation_error_deg")}
        summary[name].update(before=joining["before"], after=joining.get("after", joining["before"]),
                             seconds=result["report"]["seconds"])
        print(f"{name}: {result['registered']} of {result['frames']} frames registered (pieces before joining "
              f"{joining['before']['sizes']}, after {summary[name]['after']['sizes']}), median position error "
              f"{result['median_position_error_m']:.3f} m ({100 * result['median_position_error_fraction']:.2f} % of "
              f"the {result['extent_m']:.1f} m extent), rotation {result['median_rotation_error_deg']:.2f}°")
    os.makedirs(_OUT.value, exist_ok=True)
    with open(os.path.join(_OUT.value, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
