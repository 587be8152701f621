"""Evaluation figures in the style of the paper's Figs. 3-8 (matplotlib, Agg backend, PNG files).

All inputs are numpy arrays over the N test frames: positions (N, 3) in world metres, rotors (N, 8) in
motor order, errors (N,) in metres / degrees (the standard metrics); Fig. 8 takes one frame's points.
"""

from __future__ import annotations

import os

import numpy as np

import cga
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

FIGURES_DIR = "figures"  # an evaluation's figures, under its output directory


def save_figure(fig, path: str, dpi: int = 130) -> str:
    """Lays out ``fig``, writes it as ``path`` (its folder made when missing), closes it; returns ``path``."""
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _scatter_pair(ax, g: np.ndarray, p: np.ndarray, size: float) -> None:
    """Ground truth (green) and predictions (red) as points of ``ax`` (2-D or 3-D), with a legend."""
    for points, colour, label, order in ((g, "tab:green", "ground truth", 2), (p, "tab:red", "predicted", 3)):
        ax.scatter(*points.T, s=size, c=colour, label=label, zorder=order)
    ax.legend()


def _aerial_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the two principal directions (2, 3) of ``points``: the 'aerial' plane of the scene."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    return mean, vt[:2]


def aerial_view(gt: np.ndarray, pred: np.ndarray, path: str, title: str) -> None:
    """Fig. 3: ground-truth and predicted camera centres projected on the scene's principal plane."""
    mean, axes = _aerial_axes(gt)
    g = (gt - mean) @ axes.T
    p = (pred - mean) @ axes.T
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for a, b in zip(g, p):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.75", lw=0.4, zorder=1)
    _scatter_pair(ax, g, p, 6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("principal axis 1 (m)")
    ax.set_ylabel("principal axis 2 (m)")
    ax.set_title(title)
    save_figure(fig, path)


def rotor_scatter(gt_rotor: np.ndarray, pred_rotor: np.ndarray, path: str, title: str) -> None:
    """Fig. 4: the rotors' bivector coefficients (e12, e13, e23) as 3D points, ground truth vs predicted.

    Rotors are taken in ``cga.Motor.canonical`` form (scalar part >= 0), so that R and -R land on the same
    point.
    """
    idx = [1, 2, 4]  # e12, e13, e23 in motor order
    g, p = (np.asarray(cga.Motor(np.asarray(r)).canonical().coeffs)[:, idx] for r in (gt_rotor, pred_rotor))
    fig = plt.figure(figsize=(6.5, 6))
    ax = fig.add_subplot(projection="3d")
    _scatter_pair(ax, g, p, 5)
    ax.set_xlabel("e12")
    ax.set_ylabel("e13")
    ax.set_zlabel("e23")
    ax.set_title(title)
    save_figure(fig, path)


def histograms(pos_err: np.ndarray, rot_err: np.ndarray, path: str, title: str) -> None:
    """Fig. 5: histograms of position error (m) and rotation error (deg)."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.hist(pos_err, bins=40, color="tab:blue")
    a.axvline(np.median(pos_err), color="k", ls="--", label=f"median {np.median(pos_err):.3g} m")
    a.set_xlabel("position error (m)")
    a.set_ylabel("frames")
    a.legend()
    b.hist(rot_err, bins=40, color="tab:orange")
    b.axvline(np.median(rot_err), color="k", ls="--", label=f"median {np.median(rot_err):.3g}°")
    b.set_xlabel("rotation error (deg)")
    b.legend()
    fig.suptitle(title)
    save_figure(fig, path)


def cdfs(pos_err: np.ndarray, rot_err: np.ndarray, path: str, title: str) -> None:
    """Fig. 6: cumulative distributions of position and rotation error."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for ax, err, label in ((a, pos_err, "position error (m)"), (b, rot_err, "rotation error (deg)")):
        x = np.sort(err)
        ax.plot(x, np.arange(1, len(x) + 1) / len(x))
        ax.set_xlabel(label)
        ax.set_ylabel("share of frames")
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path)


def error_scatter(pos_err: np.ndarray, rot_err: np.ndarray, path: str, title: str) -> None:
    """Fig. 7: per-frame position error against rotation error."""
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.scatter(pos_err, rot_err, s=6, alpha=0.7)
    ax.set_xlabel("position error (m)")
    ax.set_ylabel("rotation error (deg)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    save_figure(fig, path)


def rejection_curves(curves: dict, fractions, path: str, title: str) -> None:
    """Median error of the most confident frames against the share kept, position and rotation.

    ``curves``: estimator name -> ``{"position": c, "rotation": c}``, each ``c`` the output of
    ``posenet.uncertainty.rejection_curves`` (orders ``uncertainty``, ``oracle``, ``random``) at
    ``fractions``; the oracle and random orders are drawn once, from the first estimator.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = 100.0 * np.asarray(fractions)
    for ax, part, unit in ((axes[0], "position", "m"), (axes[1], "rotation", "deg")):
        for k, (name, by_part) in enumerate(curves.items()):
            c = by_part[part]
            ax.plot(x, list(c["uncertainty"].values()), marker=".", label=name)
            if k == 0:
                ax.plot(x, list(c["oracle"].values()), "k--", label="oracle order")
                ax.plot(x, list(c["random"].values()), "k:", label="random order")
        ax.set_xlabel("most confident frames kept (%)")
        ax.set_ylabel(f"median {part} error ({unit})")
        ax.invert_xaxis()
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def reliability(position: dict, rotation: dict, path: str, title: str) -> None:
    """Predicted against observed RMS error per bin (``posenet.uncertainty.reliability``), with the
    diagonal a calibrated variance lies on."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, rel, unit in ((axes[0], position, "position (m)"), (axes[1], rotation, "rotation (deg)")):
        top = float(max(np.max(rel["predicted_rms"]), np.max(rel["observed_rms"]))) * 1.05
        ax.plot([0, top], [0, top], "k--", label="calibrated")
        ax.plot(rel["predicted_rms"], rel["observed_rms"], "o-", label="learned variance")
        ax.set_xlabel(f"predicted RMS error, {unit}")
        ax.set_ylabel(f"observed RMS error, {unit}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


POINT_CLOUD_FIGURE = "point_cloud.png"
MAX_DRAWN_POINTS = 4000


def point_cloud(by_gt: np.ndarray, by_pred: np.ndarray, path: str, title: str, cameras=None) -> None:
    """Fig. 8: one frame's observed points moved by the ground-truth motor (green) and the predicted one
    (red), ``(K, 3)`` each in world metres, as a 3D scatter; ``cameras`` optionally ``(gt, pred)`` camera
    centres ``(3,)`` drawn as triangles. At most :data:`MAX_DRAWN_POINTS` points (every k-th) are drawn."""
    stride = max(1, -(-len(by_gt) // MAX_DRAWN_POINTS))
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(projection="3d")
    for points, colour, label in ((by_gt, "tab:green", "moved by M (ground truth)"),
                                  (by_pred, "tab:red", "moved by M^ (predicted)")):
        ax.scatter(*np.asarray(points)[::stride].T, s=3, c=colour, label=label, alpha=0.7, depthshade=False)
    if cameras is not None:
        for centre, colour, label in zip(cameras, ("darkgreen", "darkred"), ("true camera", "predicted camera")):
            ax.scatter(*np.asarray(centre).reshape(3, 1), s=60, c=colour, marker="^", label=label)
    everything = np.concatenate([np.asarray(by_gt), np.asarray(by_pred)])
    ax.set_box_aspect(np.maximum(np.ptp(everything, axis=0), 1e-9 + 0.05 * np.ptp(everything, axis=0).max()))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=8)
    ax.set_title(title + (f"\n(every {stride}th point)" if stride > 1 else ""), fontsize=9)
    save_figure(fig, path)


def write_all(
    out_dir: str,
    title: str,
    gt_position: np.ndarray,
    pred_position: np.ndarray,
    gt_rotor: np.ndarray,
    pred_rotor: np.ndarray,
    pos_err: np.ndarray,
    rot_err: np.ndarray,
    point_cloud_frame: dict | None = None,
) -> list[str]:
    """Writes the five figures (Figs. 3-7) into ``out_dir``, and Fig. 8 (:data:`POINT_CLOUD_FIGURE`) when
    ``point_cloud_frame`` is given (``by_gt``, ``by_pred`` (K, 3) m, ``title``, optional ``cameras``: the
    arguments of :func:`point_cloud`); returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {
        "fig3_aerial_positions.png": lambda p: aerial_view(gt_position, pred_position, p, f"{title}: positions"),
        "fig4_rotor_bivectors.png": lambda p: rotor_scatter(gt_rotor, pred_rotor, p, f"{title}: rotors"),
        "fig5_error_histograms.png": lambda p: histograms(pos_err, rot_err, p, f"{title}: errors"),
        "fig6_error_cdfs.png": lambda p: cdfs(pos_err, rot_err, p, f"{title}: error CDFs"),
        "fig7_position_vs_rotation_error.png": lambda p: error_scatter(pos_err, rot_err, p, title),
    }
    if point_cloud_frame is not None:
        paths[POINT_CLOUD_FIGURE] = lambda p: point_cloud(path=p, **point_cloud_frame)
    written = []
    for name, fn in paths.items():
        path = os.path.join(out_dir, name)
        fn(path)
        written.append(path)
    return written
