"""puba-animate: arguments checked before any work, write errors, SIGTERM, saved trajectories."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from puba_render.cli import MAX_PHOTO_SIDE, main
from puba_render.demo_person import demo_person
from puba_render.video import read_video

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def person(write_person):
    return write_person(160)


@pytest.mark.parametrize("extra,message", [
    (["-o", "x.mov"], "unsupported format .mov"),
    (["-o", "/no/such/dir/x.mp4"], "does not exist"),
    (["--fps", "0"], "--fps"),
    (["--fps", "nan"], "--fps"),
    (["--steps", "100000000"], "at most 600 s"),
    (["--seconds", "-1"], "--seconds must be positive"),
    (["--overlay", "targets,sparkles"], "unknown sparkles"),
    (["--save-keypoints", "k.txt"], "--save-keypoints"),
    (["--min-confidence", "2"], "--min-confidence"),
])
def test_bad_arguments_fail_before_any_work(tmp_path, capsys, extra, message):
    # The photo does not exist: an argument error must be reported first, before loading it.
    argv = [str(tmp_path / "missing.png"), "--keypoints", str(tmp_path / "kp.json"), "--passive"]
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert message in err and "no such photo" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_write_error_exits_2_and_leaves_nothing(tmp_path, person, capsys, monkeypatch):
    photo, kpf, _ = person
    import puba_render.video as video

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(video.os, "replace", refuse)
    out = tmp_path / "a.mp4"
    assert main([str(photo), "--keypoints", str(kpf), "--passive", "--steps", "3",
                 "-o", str(out)]) == 2
    assert "Permission denied" in capsys.readouterr().err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_read_only_directory_is_refused_first(tmp_path, person, capsys, monkeypatch):
    photo, kpf, _ = person
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        # Root may write into a read-only directory: let the permission check see it as a
        # user's account would.
        from puba_render import cli as render_cli
        real = render_cli.os.access
        monkeypatch.setattr(render_cli.os, "access", lambda p, mode, **kw: False
                            if Path(p) == ro and mode & os.W_OK else real(p, mode, **kw))
    try:
        assert main([str(photo), "--keypoints", str(kpf), "--passive", "-o", str(ro / "a.mp4")]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o755)


def test_saved_trajectory_and_clean_first_frame(tmp_path, person):
    photo, kpf, kp = person
    out, saved = tmp_path / "a.mp4", tmp_path / "k.json"
    assert main([str(photo), "--keypoints", str(kpf), "--passive", "--seconds", "0.2",
                 "-o", str(out), "--save-keypoints", str(saved)]) == 0
    data = json.loads(saved.read_text())
    traj = np.asarray(data["trajectory"])
    assert traj.shape == (11, 13, 2)
    np.testing.assert_allclose(traj[0], kp, atol=1e-3)  # frame 0 is the photo's pose
    np.testing.assert_allclose(data["keypoints"], kp, atol=1e-3)
    frames, _ = read_video(out)
    original = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
    # Clean by default: the first frame is the photo (up to the encoder), no drawings.
    assert np.abs(frames[0].astype(int) - original.astype(int)).mean() < 2.0


def test_overlays_on_request(tmp_path, person):
    photo, kpf, kp = person
    base = [str(photo), "--keypoints", str(kpf), "--reach", f"{kp[12, 0] - 20:.0f},{kp[12, 1] - 40:.0f}",
            f"{kp[9, 0]:.0f},{kp[9, 1]:.0f}", "--steps", "4"]
    assert main(base + ["-o", str(tmp_path / "clean.mp4")]) == 0
    assert main(base + ["-o", str(tmp_path / "over.mp4"), "--overlay", "all"]) == 0
    clean, _ = read_video(tmp_path / "clean.mp4")
    over, _ = read_video(tmp_path / "over.mp4")
    diff = np.abs(clean.astype(int) - over.astype(int)).max(axis=3)
    assert (diff[0] > 60).sum() > 50  # label, skeleton and targets drawn on frame 0


def test_chained_targets_and_length(tmp_path, person):
    photo, kpf, kp = person
    out = tmp_path / "chain.mp4"
    a = f"{kp[12, 0] - 20:.0f},{kp[12, 1] - 40:.0f}"
    b = f"{kp[9, 0]:.0f},{kp[9, 1]:.0f}"
    assert main([str(photo), "--keypoints", str(kpf), "--reach", a, b, "--then", b, a,
                 "--seconds", "0.1", "-o", str(out)]) == 0
    frames, _ = read_video(out)
    assert len(frames) == 11  # two targets of 5 steps each, plus the photo


def test_big_photo_is_scaled_down_with_a_message(tmp_path, capsys):
    photo, kp = demo_person(256)
    big = cv2.resize(photo, (2200, 1100), interpolation=cv2.INTER_LINEAR)
    kp = kp * [2200 / 256, 1100 / 256]
    cv2.imwrite(str(tmp_path / "big.jpg"), cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    (tmp_path / "kp.json").write_text(json.dumps({"format": "puba-13", "keypoints": kp.tolist()}))
    assert main([str(tmp_path / "big.jpg"), "--keypoints", str(tmp_path / "kp.json"), "--passive",
                 "--steps", "1", "-o", str(tmp_path / "a.mp4")]) == 0
    assert "scaled down to 2048x1024" in capsys.readouterr().err
    frames, _ = read_video(tmp_path / "a.mp4")
    assert frames.shape[1:3] == (1024, MAX_PHOTO_SIDE)


def test_sigterm_while_encoding_leaves_no_partial_file(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "puba_render.cli", "--demo", "--steps", "2000",
                             "--out", str(out)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob(".*part*")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the video never started"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 128 + signal.SIGTERM
    assert list(out.iterdir()) == []


def test_skeleton_only_and_side_by_side_layouts(tmp_path, person):
    photo, kpf, kp = person
    base = [str(photo), "--keypoints", str(kpf), "--reach", f"{kp[12, 0] - 20:.0f},{kp[12, 1] - 40:.0f}",
            f"{kp[9, 0]:.0f},{kp[9, 1]:.0f}", "--steps", "3", "--overlay", "all"]
    assert main(base + ["-o", str(tmp_path / "sk.mp4"), "--skeleton-only"]) == 0
    assert main(base + ["-o", str(tmp_path / "sbs.mp4"), "--side-by-side"]) == 0
    assert read_video(tmp_path / "sk.mp4")[0].shape == (4, 256, 256, 3)
    assert read_video(tmp_path / "sbs.mp4")[0].shape == (4, 160, 320, 3)
