"""Writing rendered frames to files people can open: browser-playable MP4, small GIF.

pip's OpenCV has no H.264 encoder (its ``mp4v`` files do not play in browsers), so MP4 and GIF
go through the ffmpeg binary bundled with the ``imageio-ffmpeg`` wheel: H.264 in yuv420p with
``+faststart`` (plays in browsers and in slide software), and GIF through palettegen/paletteuse
(a palette fitted to the clip rather than a fixed web palette, so the files are small and
clean). Without that binary the writer falls back to OpenCV: VP9 ``.webm``, else MJPG ``.avi``.

Files are written to a temporary name in the destination directory and renamed when complete,
so a failed write (bad frame, encoder error, Ctrl-C) never leaves a truncated video behind. A
writer killed outright (SIGKILL, a power cut) cannot remove its temporary file; the name records
the writer's host and process id, and the next write to the same destination removes the
temporaries whose writer is gone.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import socket
import subprocess
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

SUPPORTED_EXTENSIONS: tuple[str, ...] = (".mp4", ".gif", ".webm", ".avi")


class VideoWriteError(RuntimeError):
    """The encoder failed; the message carries its own error text."""


def ffmpeg_executable() -> str | None:
    """Path of the bundled ffmpeg binary, or None when imageio-ffmpeg is unavailable."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:
        return None
    return exe if exe and os.path.exists(exe) else None


def _check_frame(frame: np.ndarray, index: int, size: tuple[int, int] | None) -> np.ndarray:
    f = np.asarray(frame)
    if f.ndim == 2:
        f = np.repeat(f[:, :, None], 3, axis=2)
    if f.ndim != 3 or f.shape[2] != 3:
        raise ValueError(f"frame {index}: expected an (H, W, 3) RGB image, got shape {f.shape}")
    if f.dtype != np.uint8:
        raise ValueError(f"frame {index}: expected dtype uint8, got {f.dtype}")
    if f.shape[0] == 0 or f.shape[1] == 0:
        raise ValueError(f"frame {index}: empty image {f.shape}")
    if size is not None and f.shape[:2] != size:
        raise ValueError(
            f"frame {index} has size {f.shape[1]}x{f.shape[0]} but frame 0 has "
            f"{size[1]}x{size[0]}; all frames of a video must have the same size"
        )
    return np.ascontiguousarray(f)


def _frames(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """Validated frames; the first one fixes the size."""
    size = None
    n = 0
    for n, f in enumerate(frames):
        f = _check_frame(f, n, size)
        size = f.shape[:2]
        yield f
    if size is None:
        raise ValueError("no frames to write: the frame list is empty")


def _pad_even(frame: np.ndarray) -> np.ndarray:
    # yuv420p subsamples chroma 2x2, so libx264 refuses odd sizes; repeat the last row/column.
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def _ffmpeg_args(exe: str, ext: str, width: int, height: int, fps: float, out: str, crf: int) -> list[str]:
    head = [
        exe, "-y", "-hide_banner", "-loglevel", "error",
        "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps:g}",
        "-i", "pipe:0", "-an",
    ]
    if ext == ".mp4":
        return head + [
            "-c:v", "libx264", "-preset", "medium", "-crf", str(crf), "-pix_fmt", "yuv420p",
            "-movflags", "+faststart", "-f", "mp4", out,
        ]
    if ext == ".gif":
        graph = "split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse=dither=bayer:bayer_scale=4:diff_mode=rectangle"
        return head + ["-filter_complex", graph, "-loop", "0", "-f", "gif", out]
    raise AssertionError(ext)


def _write_ffmpeg(exe: str, frames: Iterator[np.ndarray], ext: str, fps: float, tmp: str, crf: int) -> int:
    first = next(frames)
    if ext == ".mp4":
        first = _pad_even(first)
    h, w = first.shape[:2]
    # stderr goes to a file: a pipe that nobody reads can fill up and deadlock the writer.
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(
            _ffmpeg_args(exe, ext, w, h, fps, tmp, crf),
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err,
        )
        count = 0
        try:
            assert proc.stdin is not None
            proc.stdin.write(first.tobytes())
            count = 1
            for f in frames:
                if ext == ".mp4":
                    f = _pad_even(f)
                proc.stdin.write(f.tobytes())
                count += 1
            proc.stdin.close()
            rc = proc.wait()
        except BrokenPipeError:
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        if rc != 0:
            err.seek(0)
            msg = err.read().decode(errors="replace").strip()
            raise VideoWriteError(f"ffmpeg failed (exit code {rc}) writing {ext}: {msg or 'no message'}")
    return count


def _write_opencv(frames: Iterator[np.ndarray], ext: str, fps: float, tmp: str) -> int:
    fourcc = {".webm": "VP90", ".avi": "MJPG"}[ext]
    # OpenCV's encoders also need even sizes (they silently crop otherwise).
    first = _pad_even(next(frames))
    h, w = first.shape[:2]
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
    if not writer.isOpened():
        raise VideoWriteError(f"OpenCV cannot open a {fourcc} writer for {ext}")
    count = 0
    try:
        for f in _chain(first, frames):
            f = _pad_even(f)
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            count += 1
    finally:
        writer.release()
    return count


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _host_tag() -> str:
    """8 hex digits naming this machine: process ids are only meaningful on their own host
    (a destination folder may be shared with other machines)."""
    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]


def _temp_name(path: Path, ext: str) -> str:
    """A fresh hidden name next to ``path``; no file is created. The caller records the name
    before the encoder creates the file, so a termination signal arriving at any moment
    (Python runs handlers between any two bytecodes, whichever thread the kernel woke) finds
    it recorded and the clean-up removes it. The real extension stays last: OpenCV picks the
    container from the file name. The host and process id in the name let a later write find
    the file again when its writer was killed (`_remove_stale_temps`)."""
    return str(path.parent / f".{path.stem}.{_host_tag()}-{os.getpid()}.{secrets.token_hex(6)}.part{ext}")


def _writer_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    except (OverflowError, ValueError):  # not a process id this system can have
        return False
    return True


def _remove_stale_temps(path: Path) -> list[Path]:
    """Remove the temporary files of earlier writes to ``path`` (any supported extension, as
    a fallback writes another) whose writer process on this host has ended; the paths
    removed. Names without a host (written by earlier versions) count as this host's."""
    if os.name != "posix":  # os.kill(pid, 0) is a liveness probe on POSIX only
        return []
    exts = "|".join(re.escape(e) for e in SUPPORTED_EXTENSIONS)
    pattern = re.compile(rf"\.{re.escape(path.stem)}\.(?:([0-9a-f]{{8}})-)?(\d+)\.[0-9a-f]{{12}}\.part(?:{exts})")
    host = _host_tag()
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:  # the write itself reports an unusable folder
        return []
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if m is None or (m.group(1) is not None and m.group(1) != host):
            continue
        if _writer_alive(int(m.group(2))):
            continue
        try:
            os.unlink(entry.path)
        except OSError:  # gone already, or not ours to remove
            continue
        removed.append(Path(entry.path))
    return removed


def write_video(
    frames: Iterable[np.ndarray],
    path: str | os.PathLike,
    fps: float = 50.0,
    *,
    crf: int = 18,
) -> Path:
    """Write RGB uint8 frames (each (H, W, 3), all one size) to ``path``; return the path written.

    The extension picks the format: ``.mp4`` (H.264, yuv420p, faststart), ``.gif``, ``.webm``
    (VP9) or ``.avi`` (MJPG). All but GIF pad odd sizes by one edge row/column, since 4:2:0
    chroma needs even sizes; GIF keeps the exact size. If ffmpeg is missing, an
    ``.mp4`` or ``.gif`` request is written as ``.webm`` next to it (``.avi`` if VP9 is
    unavailable too), with a warning, and that path is returned. ``frames`` may be a generator;
    it is consumed once. Raises ValueError for an empty frame list, a bad or mismatched frame,
    an unknown extension or a non-positive fps, and VideoWriteError when the encoder fails; in
    every failure the destination is left untouched and no temporary file remains.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise ValueError(f"{path}: unknown video extension {ext!r}; use one of {', '.join(SUPPORTED_EXTENSIONS)}")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if not path.parent.exists():
        raise FileNotFoundError(f"{path}: directory {path.parent} does not exist")
    _remove_stale_temps(path)
    exe = ffmpeg_executable() if ext in (".mp4", ".gif") else None
    if ext in (".mp4", ".gif") and exe is None:
        path = path.with_suffix(".webm")
        warnings.warn(
            f"imageio-ffmpeg's ffmpeg is unavailable; writing {path} (VP9) instead "
            f"(pip install imageio-ffmpeg for {ext})",
            RuntimeWarning,
            stacklevel=2,
        )
        ext = ".webm"
    stream = _frames(frames)
    # Peek at the first frame before any file exists, so an empty list creates nothing.
    try:
        first = next(stream)
    except StopIteration:  # pragma: no cover - _frames raises instead
        raise ValueError("no frames to write: the frame list is empty") from None
    frames_iter = _chain(first, stream)

    written = path
    tmp = _temp_name(path, ext)
    try:
        if exe is not None:
            _write_ffmpeg(exe, frames_iter, ext, fps, tmp, crf)
        else:
            try:
                _write_opencv(frames_iter, ext, fps, tmp)
            except VideoWriteError:
                if ext != ".webm":
                    raise
                # Some OpenCV builds lack VP9; MJPG is always there. The writer fails when it
                # opens, after taking only the first frame, so the rest of the stream is intact.
                _remove(tmp)
                written = path.with_suffix(".avi")
                tmp = _temp_name(written, ".avi")
                _write_opencv(_chain(first, stream), ".avi", fps, tmp)
                warnings.warn(f"VP9 unavailable; wrote {written} (MJPG)", RuntimeWarning, stacklevel=2)
        if not os.path.exists(tmp) or os.path.getsize(tmp) == 0:
            raise VideoWriteError(f"{written}: the encoder produced an empty file")
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, written)
    except BaseException:
        _remove(tmp)
        raise
    return written


def _remove(name: str) -> None:
    try:
        os.unlink(name)
    except FileNotFoundError:
        pass


def read_video(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Read a video back as (frames (T, H, W, 3) uint8 RGB, fps); for tests and tools."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such video file")
    exe = ffmpeg_executable()
    if exe is not None:
        import imageio_ffmpeg

        reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
        meta = next(reader)
        w, h = meta["size"]
        frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]
        fps = float(meta.get("fps", 0.0))
    else:
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise VideoWriteError(f"{path}: OpenCV cannot open this video")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
        cap.release()
    if not frames:
        raise VideoWriteError(f"{path}: no frames could be decoded")
    return np.stack(frames), fps
