"""A video's frames as photos: checked before any work, decoded with PyAV (installed with ``.[colmap]``)."""

from __future__ import annotations

import os

from absl import logging


def _av():
    try:
        import av
    except ImportError as err:
        raise ImportError("PyAV is not installed: pip install -e '.[colmap]'") from err
    return av


def check_video(video: str) -> dict:
    """Opens ``video`` and returns ``{"seconds", "frames_per_second"}`` (None where the file does not say).

    Raises:
      ValueError: no such file, not a readable video, or no video stream (names the file).
    """
    if not os.path.isfile(video):
        raise ValueError(f"--video={video}: no such file")
    av = _av()
    try:
        container = av.open(video)
    except Exception as err:  # PyAV raises several types for unreadable files
        raise ValueError(f"--video={video}: not a readable video ({type(err).__name__}: {err})") from None
    with container:
        if not container.streams.video:
            raise ValueError(f"--video={video}: the file has no video stream")
        stream = container.streams.video[0]
        seconds = float(stream.duration * stream.time_base) if stream.duration and stream.time_base else None
        rate = float(stream.average_rate) if stream.average_rate else None
    return {"seconds": seconds, "frames_per_second": rate}


def extract_video_frames(video: str, fps: float, out_dir: str) -> list[str]:
    """Decodes ``video`` and writes about ``fps`` frames a second as ``out_dir/frame_00000.jpg``...;
    returns their names (frames already there, from an interrupted run of the same video, are kept)."""
    av = _av()
    if fps <= 0:
        raise ValueError(f"--fps={fps}: expected a positive number of frames a second")
    check_video(video)
    os.makedirs(out_dir, exist_ok=True)
    names, next_time = [], 0.0
    with av.open(video) as container:
        for frame in container.decode(video=0):
            if frame.time is None or frame.time + 1e-6 < next_time:
                continue
            name = f"frame_{len(names):05d}.jpg"
            path = os.path.join(out_dir, name)
            if not os.path.exists(path):
                frame.to_image().save(path + ".tmp", format="JPEG", quality=95)
                os.replace(path + ".tmp", path)
            names.append(name)
            next_time += 1.0 / fps
    if not names:
        raise ValueError(f"--video={video}: no frames could be decoded")
    logging.info("reconstruct: %d frames from %s at %g a second into %s", len(names), video, fps, out_dir)
    return names
