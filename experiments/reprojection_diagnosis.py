"""``python -m experiments.reprojection_diagnosis --scene=courtyard --out=FILE.json``: where the
reprojection loss puts a camera whose rotation is off (:mod:`experiments.studies.reprojection.probe`), on the loss
study's training frames of a synthetic scene (``configs/studies/losses.py``: its validation walks left out,
its clip and minimum depth). Writes ``FILE.json`` and prints one line per angle (docs/study.md).
"""

from __future__ import annotations

import json
import os

from absl import app, flags

from configs.studies import losses as study_config
from experiments.studies.reprojection import probe as reprojection_probe
from experiments.studies.losses import grid

_SCENE = flags.DEFINE_enum("scene", "courtyard", sorted(study_config.SCENES), "Synthetic scene of the study.")
_OUT = flags.DEFINE_string("out", None, "JSON file to write.")
_ANGLES = flags.DEFINE_list("angles", ["0", "1", "3", "6"], "Rotation errors to hold, degrees.")
_FRAMES = flags.DEFINE_integer("frames", 200, "Evenly spaced training frames probed.")
_STEPS = flags.DEFINE_integer("steps", 2000, "Adam steps over each frame's centre.")
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the turn axes.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    study = study_config.get_config()
    config = grid.run_config(study, _SCENE.value, "reprojection", {}, 0, float(study.base.lam))
    out = reprojection_probe.measure(config, [float(a) for a in _ANGLES.value], _FRAMES.value, _STEPS.value,
                                     _SEED.value)
    os.makedirs(os.path.dirname(os.path.abspath(_OUT.value)), exist_ok=True)
    with open(_OUT.value, "w") as f:
        json.dump(out, f, indent=2)
    for row in out["angles"]:
        print(f"{_SCENE.value}: rotation {row['angle_deg']:g} deg off -> best centre {row['median_shift_m']:.3f} m "
              f"from the true one (90 %: {row['p90_shift_m']:.3f} m); loss {row['median_loss_at_true_centre_px']:.1f} px "
              f"at the true centre, {row['median_loss_at_best_centre_px']:.1f} px at the best")
    print(f"-> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
