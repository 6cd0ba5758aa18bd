"""Point tracks in the layout TAP-Vid's evaluation reads.

TAP-Vid-DAVIS ships one pickle holding a dict from video name to ``{"video": (T, H, W, 3)
uint8, "points": (N, T, 2) float32, "occluded": (N, T) bool}``, the points as (x, y) divided by
the image width and height (so in [0, 1] inside the image; TAP-Vid multiplies them by its
evaluation resolution). `export_tapvid` writes that dict for an episode recorded with point
tracks and RGB, one video per camera named ``<episode file stem>/<camera>``, atomically
(``physgaia export-tapvid EP.h5 OUT.pkl``).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..atomic import write_atomic


def tapvid_video(video: np.ndarray, uv_px: np.ndarray, visible: np.ndarray) -> dict[str, np.ndarray]:
    """One TAP-Vid video entry from our per-frame tracks.

    `video` (T, H, W, 3) uint8; `uv_px` (T, N, 2) pixels and `visible` (T, N) bool, frame-major
    as episodes store them. Points not visible keep their projection where it exists (TAP-Vid
    does not score them) and (0, 0) behind the camera, where there is none.
    """
    video = np.asarray(video)
    uv_px = np.asarray(uv_px, np.float64)
    visible = np.asarray(visible)
    if video.ndim != 4 or video.shape[3] != 3 or video.dtype != np.uint8:
        raise ValueError(f"video must be (T, H, W, 3) uint8, got {video.dtype} {video.shape}")
    t, height, width, _ = video.shape
    if uv_px.ndim != 3 or uv_px.shape[0] != t or uv_px.shape[2] != 2 or visible.shape != uv_px.shape[:2] or visible.dtype != np.bool_:
        raise ValueError(
            f"tracks must be uv_px (T={t}, N, 2) and boolean visible (T, N); got {uv_px.shape} and {visible.dtype} {visible.shape}"
        )
    points = np.nan_to_num(uv_px, nan=0.0) / np.array([width, height], np.float64)
    return {
        "video": video,
        "points": np.ascontiguousarray(np.swapaxes(points, 0, 1), np.float32),
        "occluded": np.ascontiguousarray(~visible.T),
    }


def export_tapvid(episode_path: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the TAP-Vid pickle of every camera of `episode_path` that has point tracks and RGB."""
    from .episode import Episode, EpisodeFormatError

    with Episode(episode_path) as episode:
        cameras = [c for c in episode.track_cameras if c in episode.image_cameras("rgb")]
        if not cameras:
            raise EpisodeFormatError(
                f"{episode.path}: no camera has both point tracks and RGB images; record the episode from an env made "
                "with point_tracks= and 'rgb' among its observations"
            )
        videos = {}
        for camera in cameras:
            tracks = episode.tracks(camera)
            video = np.stack([episode.rgb(camera, t) for t in range(len(episode))])
            videos[f"{Path(episode_path).stem}/{camera}"] = tapvid_video(video, tracks["uv_px"], tracks["visible"])
    return write_tapvid(out, videos)


def write_tapvid(path: str | os.PathLike, videos: Mapping[str, Mapping[str, np.ndarray]]) -> Path:
    """Write `videos` (name -> `tapvid_video` entry) as a TAP-Vid-DAVIS style pickle, atomically."""
    if not videos:
        raise ValueError("no videos to write")
    return write_atomic(Path(path), pickle.dumps(dict(videos), protocol=pickle.HIGHEST_PROTOCOL))
