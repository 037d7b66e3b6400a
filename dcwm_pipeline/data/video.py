"""mp4 videos of episodes' frames (H.264 through imageio's bundled ffmpeg), for evaluate's and finetune's
evaluations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dcwm_pipeline.errors import DcwmError


def write_mp4(path: Path, frames: np.ndarray, fps: float) -> Path:
    """frames [T, H, W, 3] uint8 → H.264 mp4 (yuv420p, so every player opens it); written via a temp file."""
    import imageio.v2 as imageio

    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise DcwmError(f"cannot write a video from frames of shape {frames.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial.mp4")  # the final name appears only once the video is whole
    try:
        # its errors become one line here, not ffmpeg's log
        writer = imageio.get_writer(
            tmp,
            fps=fps,
            codec="libx264",
            quality=7,
            pixelformat="yuv420p",
            macro_block_size=16,
            ffmpeg_log_level="quiet",
        )
        try:
            for frame in frames:
                writer.append_data(frame)
        finally:
            writer.close()
        _check_whole(tmp)
        tmp.replace(path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)  # a full disk leaves no truncated video, under either name
        if isinstance(exc, OSError | RuntimeError) and not isinstance(exc, NotImplementedError):
            from dcwm_pipeline.errors import environment_problem, short

            problem = environment_problem(exc, path)
            raise DcwmError(problem or f"cannot write the video {path} ({short(exc)})") from None
        raise
    return path


def _check_whole(path: Path) -> None:
    """ffmpeg can exit without an error when it could not write the index (a full disk): an mp4 without its `moov`
    atom plays nowhere, so it must not get the final name."""
    import errno
    import shutil

    if path.is_file() and b"moov" in path.read_bytes():
        return
    if shutil.disk_usage(path.parent).free < (1 << 20):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    raise OSError(errno.EIO, "ffmpeg did not finish the video (no moov atom)", str(path))


def read_frame_count(path: Path) -> int:
    import imageio.v2 as imageio

    reader = imageio.get_reader(path)
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()
