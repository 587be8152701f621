"""Evaluation figures in the style of the paper's Figs. 3-7 (matplotlib, Agg backend, PNG files).

All inputs are numpy arrays over the N test frames: positions (N, 3) in world metres, rotors (N, 8) in
motor order, errors (N,) in metres / degrees (the standard metrics).
"""

from __future__ import annotations

import os

import numpy as np

import cga
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, path: str) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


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
    _save(fig, path)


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
    _save(fig, path)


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
    _save(fig, path)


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
    _save(fig, path)


def error_scatter(pos_err: np.ndarray, rot_err: np.ndarray, path: str, title: str) -> None:
    """Fig. 7: per-frame position error against rotation error."""
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.scatter(pos_err, rot_err, s=6, alpha=0.7)
    ax.set_xlabel("position error (m)")
    ax.set_ylabel("rotation error (deg)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    _save(fig, path)


def write_all(
    out_dir: str,
    title: str,
    gt_position: np.ndarray,
    pred_position: np.ndarray,
    gt_rotor: np.ndarray,
    pred_rotor: np.ndarray,
    pos_err: np.ndarray,
    rot_err: np.ndarray,
) -> list[str]:
    """Writes the five figures into ``out_dir`` and returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {
        "fig3_aerial_positions.png": lambda p: aerial_view(gt_position, pred_position, p, f"{title}: positions"),
        "fig4_rotor_bivectors.png": lambda p: rotor_scatter(gt_rotor, pred_rotor, p, f"{title}: rotors"),
        "fig5_error_histograms.png": lambda p: histograms(pos_err, rot_err, p, f"{title}: errors"),
        "fig6_error_cdfs.png": lambda p: cdfs(pos_err, rot_err, p, f"{title}: error CDFs"),
        "fig7_position_vs_rotation_error.png": lambda p: error_scatter(pos_err, rot_err, p, title),
    }
    written = []
    for name, fn in paths.items():
        path = os.path.join(out_dir, name)
        fn(path)
        written.append(path)
    return written
