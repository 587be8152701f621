r"""``python -m experiments.lambda_analysis --config=configs/kings.py [--poses_file=dataset_train.txt]``:
how to choose lam for a dataset's training poses.

Runs ``experiments.own_scene.lam_rule.run`` (motor coefficient magnitudes and 1D-Up point distortion over
``config.lambda_analysis.lams``, the recommended lam, the paper's Figure 2), writes
``lambda_analysis.json``, ``lambda_analysis.png`` and ``lambda_figure2.png`` into ``--output_dir`` and
prints a table.
"""

from __future__ import annotations

import os

from absl import app, flags

from experiments.core import cli
from experiments.own_scene import lam_rule

_CONFIG = cli.define_config_file("config", None, "Config file (e.g. configs/kings.py).", lock_config=True)
_OUT = flags.DEFINE_string("output_dir", None, "Where to write the JSON and PNG (default lambda_analysis/<dataset>).")
_POSES = flags.DEFINE_string("poses_file", None, "Optional Cambridge label file (dataset_train.txt) to analyse instead.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    config = _CONFIG.value
    out = _OUT.value or os.path.join("lambda_analysis", config.dataset.replace("/", "_"))
    result = lam_rule.run(config, out, _POSES.value)
    print(f"lambda analysis of {result['source']} ({result['num_poses']} poses, "
          f"median distance to the mean position {result['scene_radius_m']:.3g} m)")
    print(lam_rule.format_table(result))
    rec = result["recommendation"]
    print(f"recommended lam: {rec['lam']}  (rule: {rec['rule']}); config lam = {result['config_lam']:g}")
    print(f"Figure 2 lams: {result['figure2']['lams']}")
    files = ("lambda_analysis.json", "lambda_analysis.png", lam_rule.FIGURE2_FILE)
    print(f"wrote {', '.join(os.path.join(out, f) for f in files)}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["config"])
    app.run(main)
