r"""How to choose lam: motor coefficient magnitudes and 1D-Up point distortion over a range of lam.

``python -m experiments.lambda_analysis --config=configs/kings.py [--poses_file=dataset_train.txt]``

For every lam of ``config.lambda_analysis.lams`` and every training pose (position t, normalised as
``config.position_normalization`` as in training, camera-to-world rotation R) this measures

* the magnitudes of the motor's 8 coefficients ``M = T_t R`` (median |coefficient| over frames): the
  translation enters through ``t / lam``-sized bivectors ``e14, e24, e34`` and the ``e1234`` part, so a
  lam much larger than the scene makes positions a tiny share of the motor MSE;
* the distortion of scene points moved through spherical space instead of Euclidean space: a point at
  depth d in front of the camera (camera frame ``d * e_forward``) is moved by ``down(M up(p) M~)`` and
  compared with its Euclidean image ``R p + t``; the median (and 90th percentile) distance in metres.

Recommended lam (rule, stated in the output): the smallest lam of the grid whose median distortion at the
largest analysed depth is at most ``tolerance * depth``. Writes ``lambda_analysis.json`` and
``lambda_analysis.png`` into ``--output_dir`` and prints a table.
"""

from __future__ import annotations

import json
import os
from typing import Sequence

import numpy as np

import cga


def distortion_and_coefficients(
    position: np.ndarray,
    orientation: np.ndarray,
    lams: Sequence[float],
    depths: Sequence[float],
    forward_axis: int = 2,
) -> dict:
    """Computes the analysis for poses ``position`` (N, 3) m and ``orientation`` (N, 4) wxyz (cam-to-world).

    Returns a dict with ``lams`` (L,), ``depths`` (D,), ``coefficient_median_abs`` (L, 8) in motor order,
    ``distortion_median_m`` and ``distortion_p90_m`` (L, D), ``scene_radius_m`` (median |t - mean t|).
    Computed in float64.
    """
    import jax

    position = np.asarray(position, np.float64)
    orientation = np.asarray(orientation, np.float64)
    lams = [float(x) for x in lams]
    depths = [float(d) for d in depths]
    coeff_med = np.zeros((len(lams), 8))
    dist_med = np.zeros((len(lams), len(depths)))
    dist_p90 = np.zeros((len(lams), len(depths)))
    with jax.enable_x64(True):
        rot = np.asarray(cga.matrix_from_rotor(cga.rotor_from_quaternion(orientation)))
        for i, lam in enumerate(lams):
            motor = cga.motor_from_pose(position, orientation, lam)
            coeff_med[i] = np.median(np.abs(np.asarray(motor.coeffs)), axis=0)
            for j, d in enumerate(depths):
                p = np.zeros_like(position)
                p[:, forward_axis] = d
                euclid = np.einsum("nij,nj->ni", rot, p) + position
                spherical = np.asarray(motor.apply(p, lam))
                err = np.linalg.norm(spherical - euclid, axis=-1)
                dist_med[i, j] = np.median(err)
                dist_p90[i, j] = np.percentile(err, 90)
    radius = float(np.median(np.linalg.norm(position - position.mean(0), axis=-1)))
    return {
        "lams": lams,
        "depths": depths,
        "coefficient_names": list(cga.MOTOR_BLADE_NAMES),
        "coefficient_median_abs": coeff_med.tolist(),
        "distortion_median_m": dist_med.tolist(),
        "distortion_p90_m": dist_p90.tolist(),
        "scene_radius_m": radius,
        "num_poses": int(position.shape[0]),
    }


def recommend(result: dict, tolerance: float) -> dict:
    """Applies the rule: smallest lam whose median distortion at the largest depth <= tolerance * depth."""
    depths = result["depths"]
    j = int(np.argmax(depths))
    limit = tolerance * depths[j]
    rule = (
        f"smallest lam in the grid whose median distortion of points {depths[j]:g} m in front of the "
        f"camera is <= {tolerance:g} x {depths[j]:g} m = {limit:g} m"
    )
    for lam, row in zip(result["lams"], result["distortion_median_m"]):
        if row[j] <= limit:
            return {"lam": lam, "rule": rule, "distortion_m": row[j]}
    return {"lam": None, "rule": rule + " (no lam of the grid meets it: extend config.lambda_analysis.lams)"}


def plot(result: dict, path: str, title: str, current_lam: float | None = None) -> None:
    """Two log-log panels: coefficient magnitudes vs lam, and point distortion vs lam per depth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lams = np.asarray(result["lams"])
    coeff = np.asarray(result["coefficient_median_abs"])
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, name in enumerate(result["coefficient_names"]):
        ax0.plot(lams, np.maximum(coeff[:, k], 1e-12), marker="o", ms=3, label=name)
    ax0.set_xscale("log")
    ax0.set_yscale("log")
    ax0.set_xlabel("lam (m)")
    ax0.set_ylabel("median |coefficient|")
    ax0.set_title("training motor coefficients")
    ax0.legend(fontsize=7, ncol=2)
    dist = np.asarray(result["distortion_median_m"])
    for j, d in enumerate(result["depths"]):
        ax1.plot(lams, np.maximum(dist[:, j], 1e-12), marker="o", ms=3, label=f"depth {d:g} m")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("lam (m)")
    ax1.set_ylabel("median distortion (m)")
    ax1.set_title("spherical vs Euclidean point motion")
    for ax in (ax0, ax1):
        if current_lam:
            ax.axvline(current_lam, color="k", ls="--", lw=0.8)
        ax.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_table(result: dict) -> str:
    """Plain-text table: lam, median |coeff| of translation bivectors, distortions per depth."""
    names = result["coefficient_names"]
    trans = [names.index(n) for n in ("e14", "e24", "e34")]
    head = ["lam", "|e14,e24,e34| med", "|e1234| med"] + [f"dist@{d:g}m med" for d in result["depths"]]
    rows = [" | ".join(f"{h:>16}" for h in head)]
    for i, lam in enumerate(result["lams"]):
        c = np.asarray(result["coefficient_median_abs"][i])
        vals = [f"{lam:g}", f"{c[trans].mean():.3g}", f"{c[names.index('e1234')]:.3g}"]
        vals += [f"{x:.3g}" for x in result["distortion_median_m"][i]]
        rows.append(" | ".join(f"{v:>16}" for v in vals))
    return "\n".join(rows)


def run(config, output_dir: str, poses_file: str | None = None) -> dict:
    """Loads the training poses (the TFDS ``train`` split, prepared if needed, or a Cambridge label file),
    analyses them and writes the JSON and the plot into ``output_dir``; returns the result dict."""
    from datasets import frames, targets
    from experiments import config_check, poses as poses_lib

    config_check.validate(config)
    if poses_file:
        poses = poses_lib.read_cambridge_labels(poses_file)
        source = os.fspath(poses_file)
    else:
        table = frames.load_poses(config, "train")
        poses = {"position": table.position, "orientation": table.orientation}
        source = f"{config.dataset}:train"
    cfg = config.lambda_analysis
    # The motors training uses: positions normalised as config.position_normalization says (lam, depths
    # and distortions are in those units; converted back to metres below).
    norm = targets.PositionNormalization.from_positions(poses["position"], config.position_normalization)
    result = distortion_and_coefficients(
        norm.encode(poses["position"]), poses["orientation"], cfg.lams,
        [d / norm.scale for d in cfg.depths], cfg.forward_axis,
    )
    result["depths"] = [float(d) for d in cfg.depths]
    for key in ("distortion_median_m", "distortion_p90_m"):
        result[key] = (np.asarray(result[key]) * norm.scale).tolist()
    result["scene_radius_m"] *= norm.scale
    result["position_normalization"] = {"mode": config.position_normalization, **norm.to_dict()}
    result["source"] = source
    result["config_lam"] = float(config.lam)
    result["recommendation"] = recommend(result, cfg.tolerance)
    os.makedirs(output_dir, exist_ok=True)
    with open(os.path.join(output_dir, "lambda_analysis.json"), "w") as f:
        json.dump(result, f, indent=2)
    plot(result, os.path.join(output_dir, "lambda_analysis.png"), source, float(config.lam))
    return result


def main(argv):
    del argv
    from absl import flags

    config = flags.FLAGS.config
    out = flags.FLAGS.output_dir or os.path.join("lambda_analysis", config.dataset.replace("/", "_"))
    result = run(config, out, flags.FLAGS.poses_file)
    print(f"lambda analysis of {result['source']} ({result['num_poses']} poses, "
          f"median distance to the mean position {result['scene_radius_m']:.3g} m)")
    print(format_table(result))
    rec = result["recommendation"]
    print(f"recommended lam: {rec['lam']}  (rule: {rec['rule']}); config lam = {result['config_lam']:g}")
    print(f"wrote {os.path.join(out, 'lambda_analysis.json')} and {os.path.join(out, 'lambda_analysis.png')}")


if __name__ == "__main__":
    from absl import app, flags
    from ml_collections import config_flags

    config_flags.DEFINE_config_file("config", None, "Config file (e.g. configs/kings.py).", lock_config=True)
    flags.DEFINE_string("output_dir", None, "Where to write the JSON and PNG (default lambda_analysis/<dataset>).")
    flags.DEFINE_string("poses_file", None, "Optional Cambridge label file (dataset_train.txt) to analyse instead.")
    flags.mark_flags_as_required(["config"])
    app.run(main)
