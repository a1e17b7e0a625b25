import json

import numpy as np

from puba_render.cli import main
from puba_render.demo_person import demo_person, rest_keypoints
from puba_render.video import read_video


def test_demo_writes_a_gif(tmp_path, capsys):
    out = tmp_path / "demo.gif"
    assert main(["--demo", "--steps", "12", "-o", str(out), "--fps", "25"]) == 0
    frames, fps = read_video(out)
    assert frames.shape == (12, 256, 256, 3) and fps == 25
    assert "wrote" in capsys.readouterr().out


def test_photo_keypoints_and_motion_files(tmp_path):
    import cv2

    photo, kp = demo_person(200)
    cv2.imwrite(str(tmp_path / "p.png"), cv2.cvtColor(photo, cv2.COLOR_RGB2BGR))
    (tmp_path / "kp.json").write_text(json.dumps({"format": "puba-13", "keypoints": kp.tolist()}))
    motion = np.repeat(rest_keypoints()[None], 8, axis=0)
    motion[:, 12] += np.linspace(0, -30, 8)[:, None]
    np.save(tmp_path / "m.npy", motion)
    out = tmp_path / "a.mp4"
    rc = main(["--photo", str(tmp_path / "p.png"), "--keypoints", str(tmp_path / "kp.json"),
               "--motion", str(tmp_path / "m.npy"), "-o", str(out), "--side-by-side"])
    assert rc == 0
    frames, _ = read_video(out)
    assert frames.shape == (8, 200, 400, 3)


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["--photo", str(tmp_path / "missing.png"), "--keypoints", "x.json"]) == 2
    assert "no such photo" in capsys.readouterr().err
    assert main([]) == 2
    assert not list(tmp_path.iterdir())
