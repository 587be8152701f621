"""The ``lam`` rule: motor coefficient magnitudes and 1D-Up point distortion over a range of lam, the
recommended lam of a dataset's training poses (``python -m experiments.lambda_analysis``) and of a user's
reconstruction (:func:`recommended_lam`, what ``experiments.reconstruct`` writes into its report).

lam sets how positions enter the motor ``M = T_t R``: through ``t / lam``-sized parts, so a lam much
larger than the scene makes positions a tiny share of the motor MSE, while a small one moves points far
through spherical space instead of Euclidean space. For every lam of ``config.lambda_analysis.lams`` and
every training pose (positions (N, 3) normalised as in training, camera-to-world quaternions (N, 4)) this
measures both (:func:`distortion_and_coefficients`), recommends a lam (:func:`recommend`, the rule stated
in the output), and :func:`run` writes ``lambda_analysis.json``, ``lambda_analysis.png`` and the paper's
Figure 2 (``lambda_figure2.png``, :func:`figure2`).
"""

from __future__ import annotations

import json
import os
from typing import Sequence

import jax
import numpy as np
from scipy.spatial.transform import Rotation

import cga
from configs import default
from datasets import frames, targets
from experiments.core import config_check
from experiments.evaluation import baselines, plots


def distortion_and_coefficients(
    position: np.ndarray,
    orientation: np.ndarray,
    lams: Sequence[float],
    depths: Sequence[float],
    forward_axis: int = 2,
) -> dict:
    """Computes the analysis for poses ``position`` (N, 3) m and ``orientation`` (N, 4) wxyz (cam-to-world).

    For each lam: the magnitudes of the motor's 8 coefficients ``M = T_t R`` (median |coefficient| over
    frames; the translation enters through ``t / lam``-sized bivectors ``e14, e24, e34`` and the ``e1234``
    part), and the distortion of scene points moved through spherical space: a point at depth d in front
    of the camera (camera frame ``d * e_forward``, ``forward_axis`` its axis) is moved by
    ``down(M up(p) M~)`` and compared with its Euclidean image ``R p + t``; the median and 90th
    percentile distance in metres.

    Returns a dict with ``lams`` (L,), ``depths`` (D,), ``coefficient_median_abs`` (L, 8) in motor order,
    ``distortion_median_m`` and ``distortion_p90_m`` (L, D), ``scene_radius_m`` (median |t - mean t|).
    Computed in float64.
    """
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
    """Applies the rule: the smallest lam of the grid whose median distortion at the largest analysed depth
    is <= ``tolerance * depth``; returns ``{"lam", "rule", "distortion_m"}`` (``lam`` None when no lam of
    the grid meets it)."""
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
    lams = np.asarray(result["lams"])
    coeff = np.asarray(result["coefficient_median_abs"])
    fig, (ax0, ax1) = plots.plt.subplots(1, 2, figsize=(11, 4.2))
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
    plots.save_figure(fig, path, dpi=120)


FIGURE2_FILE = "lambda_figure2.png"


def figure2_lams(grid: Sequence[float], centre: float, extra: float | None = None) -> list[float]:
    """The lams of Figure 2: the values of ``grid`` nearest (in log) to ``centre / 10``, ``centre`` and
    ``10 * centre``, plus ``extra`` when it is a grid value; sorted, without repeats. :func:`run` centres
    them on the recommended lam (the config's lam when none is recommended), ``extra`` the config's."""
    grid = np.asarray(grid, np.float64)
    chosen = {float(grid[np.argmin(np.abs(np.log(grid / (centre * f))))]) for f in (0.1, 1.0, 10.0)}
    if extra is not None and np.any(np.isclose(grid, extra)):
        chosen.add(float(extra))
    return sorted(chosen)


def up_images(position: np.ndarray, lams: Sequence[float]) -> np.ndarray:
    """``cga.up(t, lam)`` of positions ``(N, 3)`` for each lam: ``(L, N, 4)`` on ``e1..e4``, float64, unit."""
    with jax.enable_x64(True):
        t = np.asarray(position, np.float64)
        return np.stack([np.asarray(cga.up(t, float(lam)))[..., 1:5] for lam in lams])


def figure2(position: np.ndarray, lams: Sequence[float], path: str, title: str) -> dict:
    """Draws the paper's Figure 2 to ``path``: camera centres ``position`` (N, 3) in target units (normalised
    as the motors see them), in their order (colour = frame index), beside their 1D-Up images
    ``cga.up(t, lam)`` on the unit sphere of ``e1..e4`` for each of ``lams`` (:func:`figure2_lams`).

    A point X of ``S^3`` is drawn by ``(X.u1, X.u2, X.e4)``, with ``u1, u2`` the trace's two principal
    directions: the e1..e3 part of ``up(t)`` is parallel to ``t``, so a planar trace lands exactly on this
    2-sphere through ``e4`` (the origin's image, the top pole), a non-planar one inside it by its dropped
    ``u3`` part. Small lam wraps the trace far round the sphere, large lam keeps it near ``e4``.

    Returns its data for the JSON: ``file``, ``lams``, ``projection``, ``view_axes`` (u1, u2), per lam
    ``median_angle_from_e4_deg`` and ``max_angle_from_e4_deg`` (the angle on ``S^3`` between ``up(t)``
    and ``e4``) and ``max_off_sphere`` (1 - drawn radius, 0 for a planar trace)."""
    position = np.asarray(position, np.float64)
    images = up_images(position, lams)
    axes = np.linalg.svd(position, full_matrices=False)[2][:2]  # about the origin, which up() maps to e4
    drawn = np.concatenate([images[..., :3] @ axes.T, images[..., 3:]], axis=-1)  # (L, N, 3)
    angle = np.degrees(np.arccos(np.clip(images[..., 3], -1.0, 1.0)))
    colour = np.arange(len(position))
    fig = plots.plt.figure(figsize=(4.2 * (len(lams) + 1), 4.4))
    ax = fig.add_subplot(1, len(lams) + 1, 1, projection="3d")
    ax.scatter(*position.T, c=colour, cmap="viridis", s=4, depthshade=False)
    ax.scatter(0, 0, 0, c="k", marker="*", s=80)
    ax.set_box_aspect(np.maximum(np.ptp(position, axis=0), 0.15 * np.ptp(position, axis=0).max() + 1e-12))
    ax.set_title("camera centres (target units, as the motors see them)\n* = origin", fontsize=9)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    sphere = (np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v))
    for k, lam in enumerate(lams):
        ax = fig.add_subplot(1, len(lams) + 1, k + 2, projection="3d")
        ax.plot_wireframe(*sphere, color="0.8", lw=0.4)
        ax.scatter(*drawn[k].T, c=colour, cmap="viridis", s=4, depthshade=False)
        ax.scatter(0, 0, 1, c="k", marker="*", s=80)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("u1")
        ax.set_ylabel("u2")
        ax.set_zlabel("e4")
        ax.set_title(f"up(t, lam = {lam:g}); * = e4\nmedian angle from e4 {np.median(angle[k]):.0f}°", fontsize=9)
    fig.suptitle(f"{title}: training camera trace and its 1D-Up images")
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=110)
    plots.plt.close(fig)
    return {
        "file": os.path.basename(path),
        "lams": [float(x) for x in lams],
        "projection": "S^3 point X drawn as (X.u1, X.u2, X.e4), u1, u2 = principal directions of the trace",
        "view_axes": axes.tolist(),
        "median_angle_from_e4_deg": np.median(angle, axis=1).tolist(),
        "max_angle_from_e4_deg": angle.max(axis=1).tolist(),
        "max_off_sphere": float(np.max(1.0 - np.linalg.norm(drawn, axis=-1))),
    }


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
    analyses them and writes the JSON, the plot and Figure 2 (``result["figure2"]``: its lams and data)
    into ``output_dir``; returns the result dict."""
    config_check.check(config)
    if poses_file:
        poses = baselines.read_cambridge_labels(poses_file)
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
    centre = result["recommendation"]["lam"] or float(config.lam)
    result["figure2"] = figure2(norm.encode(poses["position"]), figure2_lams(cfg.lams, centre, float(config.lam)),
                                os.path.join(output_dir, FIGURE2_FILE), source)
    with open(os.path.join(output_dir, "lambda_analysis.json"), "w") as f:
        json.dump(result, f, indent=2)
    plot(result, os.path.join(output_dir, "lambda_analysis.png"), source, float(config.lam))
    return result


def point_depths(model_frames) -> tuple[float, float]:
    """The median and 90th-percentile depth (model units) of the points the registered frames
    ``model_frames`` (``datasets.colmap_scene.colmap_model.Frame``) observe."""
    depths = []
    for f in model_frames:
        if len(f.points):
            r = Rotation.from_quat(np.r_[f.orientation[1:], f.orientation[:1]]).as_matrix()
            depths.append(((f.points - f.position) @ r)[:, 2])
    values = np.concatenate(depths) if depths else np.array([1.0])
    values = values[values > 0]
    return float(np.median(values)), float(np.percentile(values, 90))


def recommended_lam(model_frames, depths: tuple[float, float]) -> dict:
    """``experiments.lambda_analysis``' rule on the registered poses (centred positions, the default grid and
    tolerance), with the distortion depths ``depths`` (model units)."""
    cfg = default.get_config().lambda_analysis
    position = np.array([f.position for f in model_frames])
    orientation = np.array([f.orientation for f in model_frames])
    norm = targets.PositionNormalization.from_positions(position, "center")
    result = distortion_and_coefficients(norm.encode(position), orientation, cfg.lams, depths,
                                                         cfg.forward_axis)
    return recommend(result, cfg.tolerance)
