import os

import numpy as np
import pytest

from puba_render import video
from puba_render.video import read_video, write_video


def _frames(n=12, h=48, w=64):
    # Smooth content with a moving block: what renders look like, and what codecs keep.
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 // max(w - 1, 1), yy * 255 // max(h - 1, 1), np.full_like(xx, 90)], -1)
    frames = []
    for i in range(n):
        f = base.astype(np.uint8).copy()
        f[10:20, 2 * i : 2 * i + 10] = (250, 250, 250)
        frames.append(f)
    return frames


@pytest.mark.parametrize("ext,fps", [(".mp4", 50), (".mp4", 30), (".gif", 50), (".gif", 25)])
def test_video_reads_back_with_count_size_fps(tmp_path, ext, fps):
    frames = _frames()
    path = write_video(frames, tmp_path / f"clip{ext}", fps=fps)
    assert path == tmp_path / f"clip{ext}" and path.stat().st_size > 0
    back, got_fps = read_video(path)
    assert back.shape == (12, 48, 64, 3)
    assert got_fps == pytest.approx(fps, rel=0.02)
    # Lossy, but the content must be the same picture (not black, not shifted).
    err = np.abs(back.astype(float) - np.stack(frames).astype(float)).mean()
    assert err < (12 if ext == ".mp4" else 40)
    assert os.listdir(tmp_path) == [f"clip{ext}"]


def test_mp4_is_h264_yuv420p_faststart(tmp_path):
    path = write_video(_frames(5), tmp_path / "a.mp4", fps=50)
    data = path.read_bytes()
    assert b"avc1" in data[:4096] or b"avc1" in data  # H.264 sample entry
    # faststart puts the moov atom before mdat.
    assert data.find(b"moov") < data.find(b"mdat")


def test_odd_size_is_padded_for_mp4_and_kept_for_gif(tmp_path):
    frames = _frames(4, 37, 51)
    back, _ = read_video(write_video(frames, tmp_path / "odd.mp4", fps=10))
    assert back.shape == (4, 38, 52, 3)
    back, _ = read_video(write_video(frames, tmp_path / "odd.gif", fps=10))
    assert back.shape == (4, 37, 51, 3)


@pytest.mark.parametrize("ext", [".mp4", ".gif", ".webm"])
def test_mismatched_sizes_raise_and_leave_nothing(tmp_path, ext):
    frames = _frames(5) + [np.zeros((10, 10, 3), np.uint8)]
    target = tmp_path / f"bad{ext}"
    with pytest.raises(ValueError, match="frame 5 has size 10x10"):
        write_video(frames, target)
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_existing_file_survives_a_failed_write(tmp_path):
    target = tmp_path / "keep.mp4"
    write_video(_frames(3), target)
    before = target.read_bytes()

    def broken():
        yield from _frames(2)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError, match="crashed"):
        write_video(broken(), target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.mp4"]


def test_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        write_video([], tmp_path / "e.mp4")
    with pytest.raises(ValueError, match="unknown video extension"):
        write_video(_frames(2), tmp_path / "e.mov")
    with pytest.raises(ValueError, match="uint8"):
        write_video([np.zeros((8, 8, 3), np.float32)], tmp_path / "e.mp4")
    with pytest.raises(ValueError, match="fps"):
        write_video(_frames(2), tmp_path / "e.mp4", fps=0)
    with pytest.raises(FileNotFoundError):
        write_video(_frames(2), tmp_path / "nodir" / "e.mp4")
    assert os.listdir(tmp_path) == []


def test_fallback_without_ffmpeg_writes_webm(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_executable", lambda: None)
    with pytest.warns(RuntimeWarning, match="unavailable"):
        path = write_video(_frames(6), tmp_path / "x.mp4", fps=25)
    assert path.suffix in (".webm", ".avi") and path.exists()
    back, fps = read_video(path)
    assert back.shape[0] == 6 and back.shape[1:3] == (48, 64)
    assert fps == pytest.approx(25, rel=0.05)
    assert os.listdir(tmp_path) == [path.name]


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path, write_person):
    """puba-animate killed with SIGKILL while encoding cannot clean up; the next run to the
    same place does, and leaves the temporaries of live writers and other outputs alone."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from puba_render.cli import main

    photo, kpf, _ = write_person(96)
    out = tmp_path / "a.mp4"
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen([sys.executable, "-m", "puba_render.cli", str(photo), "--keypoints", str(kpf),
                             "--passive", "--steps", "20000", "-o", str(out)],
                            env=dict(os.environ, PYTHONPATH=str(root)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".a.*.part.mp4")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the video never started"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stale = list(tmp_path.glob(".a.*.part.mp4"))
    assert len(stale) == 1 and f"-{proc.pid}." in stale[0].name
    host = video._host_tag()
    live = Path(video._temp_name(out, ".mp4"))  # this process is alive: kept
    other = tmp_path / f".b.{host}-{proc.pid}.{'0' * 12}.part.mp4"  # another output
    elsewhere = tmp_path / f".a.{'f' * 8 if host != 'f' * 8 else '0' * 8}-{proc.pid}.{'0' * 12}.part.mp4"
    for p in (live, other, elsewhere):
        p.write_bytes(b"x")
    assert main([str(photo), "--keypoints", str(kpf), "--passive", "--steps", "2", "-o", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == sorted(
        p.name for p in (live, other, elsewhere))
    assert len(read_video(out)[0]) == 3
