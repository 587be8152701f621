"""``reconstruction_report.json`` in words, for the terminal (docs/own_scene.md explains each line)."""

from __future__ import annotations


def _cameras(report: dict) -> list[str]:
    cameras = report.get("cameras", [])
    if not cameras:
        return []
    lines = [f"cameras: {len(cameras)} ({report.get('camera_mode', 'auto')} mode"
             + (", known calibration held fixed)" if report.get("intrinsics") else ")")]
    for camera in cameras[:8]:
        lines.append(f"  camera {camera['camera_id']}: {camera['model']} {camera['width']}x{camera['height']}, "
                     f"focal {camera['focal_px']:.0f} px, {camera['images']} images (first {camera['first_image']})")
    if len(cameras) > 8:
        lines.append(f"  ... and {len(cameras) - 8} more (reconstruction_report.json lists them)")
    return lines


def _inputs(report: dict) -> list[str]:
    lines = []
    exif = report.get("exif") or {}
    if exif.get("rotated") or exif.get("heif"):
        lines.append(f"photos: {exif.get('rotated', 0)} written upright from their EXIF rotation, {exif.get('heif', 0)} "
                     f"HEIC converted to JPEG (copies in {exif.get('folder')}/; your photos are untouched)")
    if report.get("unreadable"):
        shown = ", ".join(u["image"] for u in report["unreadable"][:5])
        lines.append(f"WARNING: {len(report['unreadable'])} unreadable files left out (--skip_unreadable): {shown}")
    if report.get("other_files"):
        shown = ", ".join(report["other_files"][:5]) + (" ..." if len(report["other_files"]) > 5 else "")
        lines.append(f"note: {len(report['other_files'])} files are not images and were not used: {shown}")
    reused = report.get("reused") or {}
    if reused.get("features") or reused.get("pairs"):
        lines.append(f"resumed: features of {reused.get('features', 0)} images and {reused.get('pairs', 0)} matched "
                     "pairs reused from the scene's database")
    for entry in report.get("replaced", []):
        lines.append(f"replaced {entry} (written by an earlier run)")
    return lines


def describe(report: dict, out_dir: str) -> str:
    """The report in words: the model, the cameras, the inputs, the warnings and what to run next."""
    lines = [f"reconstruction of {report['images']} images ({report['matcher']} matching, "
             f"{report['camera_model']} camera{', undistorted' if report['undistorted'] else ''}): "
             f"{report['registered']} registered in the largest of {report['models']} piece(s) "
             f"(sizes {report['model_sizes']}), {report['points']} points, mean reprojection error "
             f"{report['mean_reprojection_error_px']:.2f} px, {report['seconds']['total']:.0f} s"]
    lines += _cameras(report) + _inputs(report)
    for tried in (report.get("joining") or {}).get("tried", []):
        lines.append(f"joining pieces: {tried}")
    if report["unregistered"]:
        shown = ", ".join(report["unregistered"][:10]) + (" ..." if len(report["unregistered"]) > 10 else "")
        lines.append(f"WARNING: {len(report['unregistered'])} images are not in the model and will not be used: {shown}")
    if report["models"] > 1 and report["registered"] == report["images"]:
        lines.append(f"note: COLMAP also made {report['models'] - 1} smaller piece(s), of images the model used "
                     "already holds: nothing is left out")
    elif report["models"] > 1:
        lines.append(f"WARNING: the images fell into {report['models']} separate pieces; only the largest is used "
                     "(take more photos joining the places, turning slowly: docs/own_scene.md)")
    if report["scale"] is None:
        lines.append("WARNING: the units are ARBITRARY (no --scale_from or --scale): every error reported later is "
                     "in model units, not metres")
    else:
        lines.append(f"units: metres (scale factor {report['scale']:.6g})")
    lam = report["lambda_analysis"]["lam"]
    lines.append(f"recommended lam {lam} (experiments.lambda_analysis' rule at depth "
                 f"{report['point_depths']['p90']:.3g}); scene directory: {out_dir}")
    lines.append(f"next: python -m experiments.train --config=configs/own_scene.py:{out_dir} --workdir=runs/own")
    return "\n".join(lines)
