"""Decode the frames of an mp4 (any codec FFmpeg reads: AV1, H.264, HEVC, ...) at given timestamps, with PyAV.

    frames_NHWC, found = decode_frames("videos/observation.images.image/chunk-000/file-000.mp4",
                                       [12.3, 12.4, 12.5], tolerance_s=0.04)

Frame k of the result is the decoded frame whose presentation time (`pts * time_base`, seconds, as LeRobot
reads it) is nearest to `timestamps[k]`, if one lies within `tolerance_s`; `found[k]` says whether one did (a
video shorter than the timestamps asked for leaves the tail False). Decoding starts at the key frame before the
first timestamp (a seek) and stops after the last, so one episode of a long multi-episode file costs only its
own frames. PyAV is imported on first use.
"""

from __future__ import annotations

import numpy as np


def decode_frames(path, timestamps, *, tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(uint8 [N, H, W, 3] RGB frames, bool [N] found) for the N ascending `timestamps` (seconds).

    Frames not found are all-zero. Raises `av.error.FFmpegError` (e.g. `InvalidDataError`) on an unreadable
    file; the caller names the file and episode.
    """
    import av

    want_N = np.asarray(timestamps, np.float64)
    n = len(want_N)
    found_N = np.zeros(n, bool)
    out = None
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        tb = stream.time_base
        if n and want_N[0] > tolerance_s:
            container.seek(max(0, int((want_N[0] - tolerance_s) / tb)), stream=stream, backward=True, any_frame=False)
        k = 0
        for frame in container.decode(stream) if n else ():
            if frame.pts is None:
                continue
            t = float(frame.pts * tb)
            while k < n and t > want_N[k] + tolerance_s:  # no frame for want_N[k]: passed it
                k += 1
            if k >= n:
                break
            if abs(t - want_N[k]) <= tolerance_s:
                rgb = frame.to_ndarray(format="rgb24")
                if out is None:
                    out = np.zeros((n, *rgb.shape), np.uint8)
                out[k], found_N[k] = rgb, True
                k += 1
            if k >= n:
                break
    return (np.zeros((n, 0, 0, 3), np.uint8) if out is None else out), found_N
