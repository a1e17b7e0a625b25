import json

import numpy as np
import pytest

from puba_render.cli import main
from puba_render.demo_person import rest_keypoints
from puba_render.video import read_video


@pytest.fixture()
def person(write_person):
    return write_person(200)


def test_motion_file_replay(tmp_path, person):
    photo, kpf, _ = person
    motion = np.repeat(rest_keypoints()[None], 8, axis=0)
    motion[:, 12] += np.linspace(0, -30, 8)[:, None]
    np.save(tmp_path / "m.npy", motion)
    out = tmp_path / "a.mp4"
    rc = main([str(photo), "--keypoints", str(kpf), "--motion", str(tmp_path / "m.npy"),
               "-o", str(out), "--side-by-side"])
    assert rc == 0
    frames, _ = read_video(out)
    assert frames.shape == (8, 200, 400, 3)


def test_passive_and_push_on_the_learned_model(tmp_path, person, tiny_model, capsys):
    photo, kpf, _ = person
    base = [str(photo), "--keypoints", str(kpf), "--passive", "--steps", "20",
            "--model-path", str(tiny_model), "--no-smooth"]
    assert main(base + ["-o", str(tmp_path / "calm.mp4")]) == 0
    assert main(base + ["-o", str(tmp_path / "push.mp4"),
                        "--push", "joint=waist_lateral,start=2,end=12,torque=250"]) == 0
    calm, fps = read_video(tmp_path / "calm.mp4")
    pushed, _ = read_video(tmp_path / "push.mp4")
    assert calm.shape == pushed.shape == (21, 200, 200, 3) and fps == 50
    first = np.abs(calm[0].astype(int) - pushed[0].astype(int)).mean()
    last = np.abs(calm[-1].astype(int) - pushed[-1].astype(int)).mean()
    print("mean abs frame difference: first", first, "last", last)
    assert first < 1.0  # the same start (up to H.264 noise) ...
    assert last > 3 * first + 1.0  # ... and a visibly different end
    assert "wrote" in capsys.readouterr().out


def test_bad_inputs_fail_cleanly(tmp_path, person, capsys):
    photo, kpf, kp = person
    out = tmp_path / "never.mp4"
    cases = [
        ([str(tmp_path / "missing.png"), "--keypoints", str(kpf), "--passive"], "no such photo"),
        ([str(photo), "--passive"], "no keypoints"),
        ([str(photo), "--keypoints", str(kpf)], "choose one of"),
        ([str(photo), "--keypoints", str(kpf), "--reach", "10,10", "999,10"], "outside"),
        ([str(photo), "--keypoints", str(kpf), "--reach", "10,x", "20,20"], "X,Y"),
        ([str(photo), "--keypoints", str(kpf), "--passive", "--push", "joint=waist"], "needs"),
    ]
    bad_track = np.full((21, 2, 2), 50.0)
    bad_track[3, 0, 1] = np.nan
    np.save(tmp_path / "nan.npy", bad_track)
    cases.append(([str(photo), "--keypoints", str(kpf), "--track", str(tmp_path / "nan.npy"),
                   "--steps", "20"], "NaN"))
    np.save(tmp_path / "short.npy", np.full((5, 2, 2), 50.0))
    cases.append(([str(photo), "--keypoints", str(kpf), "--track", str(tmp_path / "short.npy"),
                   "--steps", "20"], "points per wrist"))
    outside = kp.copy()
    outside[9] = [500.0, 10.0]
    (tmp_path / "out.json").write_text(json.dumps({"format": "puba-13",
                                                   "keypoints": outside.tolist()}))
    cases.append(([str(photo), "--keypoints", str(tmp_path / "out.json"), "--passive"],
                  "outside"))
    broken = kp.tolist()
    broken[4][1] = float("nan")  # json writes NaN, and Python's reader takes it
    (tmp_path / "nan.json").write_text(json.dumps({"format": "puba-13", "keypoints": broken}))
    cases.append(([str(photo), "--keypoints", str(tmp_path / "nan.json"), "--passive"],
                  "keypoints with NaN or infinite values: thorax"))
    for argv, message in cases:
        assert main(argv + ["-o", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert message in err, (argv, err)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".mp4", ".tmp")]


def test_targets_on_the_photos_edge_are_valid(tmp_path, person):
    """The built-in person fills the canonical image as the photo does: the photo's edge maps
    to the canonical edge, where rounding once put x = 0 at -5.7e-14 and refused it."""
    photo, kpf, _ = person
    out = tmp_path / "edge.mp4"
    assert main([str(photo), "--keypoints", str(kpf), "--reach", "100,100", "0,199",
                 "--then", "199,199", "0,0", "--steps", "2", "-o", str(out)]) == 0
    assert len(read_video(out)[0]) == 5


def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["--demo", "--steps", "6", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for name in ("reach", "track", "push", "passive"):
        frames, fps = read_video(out / f"{name}.mp4")
        # The push scene lasts until 1 s after its push (t = 20-30) whatever --steps says.
        assert frames.shape == (81 if name == "push" else 7, 256, 256, 3) and fps == 50
        assert str(out / f"{name}.mp4") in printed
    # The push scene shows the push and the recovery from it.
    line = next(l for l in printed.splitlines() if l.startswith("push"))
    pushed = float(line.split("thorax pushed ")[1].split()[0])
    after = float(line.split("px, ")[1].split()[0])
    assert pushed > 3.0 and after < 0.5 * pushed, line
    # The reach scene brings the wrists closer to their targets.
    line = next(l for l in printed.splitlines() if l.startswith("reach"))
    start_err, end_err = [float(v.split()[0]) for v in line.split("error ")[1].split(", ")]
    assert end_err < start_err


def test_reach_with_the_shipped_policy(tmp_path, person):
    photo, kpf, kp = person
    out = tmp_path / "reach.gif"
    target = f"{kp[12, 0] - 30:.0f},{kp[12, 1] - 60:.0f}"
    assert main([str(photo), "--keypoints", str(kpf), "--reach", target,
                 f"{kp[9, 0]:.0f},{kp[9, 1]:.0f}", "--steps", "20", "-o", str(out),
                 "--fps", "25"]) == 0
    frames, fps = read_video(out)
    assert frames.shape[0] == 21 and fps == 25


def test_a_user_mask_decides_what_moves(tmp_path, person, capsys):
    """--mask: a mask that leaves out the right hand keeps the hand where it is in the photo,
    while the arm reaches; a mask of another size is refused with both sizes."""
    import cv2

    from puba_env.skeleton import KEYPOINT_INDEX as K
    photo, kpf, kp = person
    img = cv2.imread(str(photo))
    mask = np.full(img.shape[:2], 255, np.uint8)
    hand = kp[K["r_wrist"]].round().astype(int)
    cv2.circle(mask, tuple(int(v) for v in hand), 12, 0, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    out = tmp_path / "m.mp4"
    reach = [f"{hand[0] - 40},{hand[1] - 60}", f"{int(kp[K['l_wrist']][0])},{int(kp[K['l_wrist']][1])}"]
    assert main([str(photo), "--keypoints", str(kpf), "--mask", str(tmp_path / "mask.png"),
                 "--reach", *reach, "--steps", "25", "-o", str(out)]) == 0
    frames, _ = read_video(out)
    y, x = hand[1], hand[0]
    still = np.abs(frames[-1][y - 3:y + 4, x - 3:x + 4].astype(int) - frames[0][y - 3:y + 4, x - 3:x + 4].astype(int))
    assert still.mean() < 12  # the masked-out hand stayed (video coding aside)
    cv2.imwrite(str(tmp_path / "small.png"), mask[:-7])
    assert main([str(photo), "--keypoints", str(kpf), "--mask", str(tmp_path / "small.png"),
                 "--reach", *reach, "-o", str(out)]) == 2
    assert "must be the same size" in capsys.readouterr().err


def test_a_studio_take_file_replays_its_segments_pushes_and_world(tmp_path, person, capsys):
    """A take's --track file (what the studio keeps) needs no --keypoints, and plays its track
    and reach segments, its per-step push torques and its world: the frames of the Animator
    given the same plan; the --save-keypoints file then draws back as it is with --motion."""
    from puba_render.animator import WRISTS, Animator
    from puba_render.take import SegmentSpec, Take, read_take, save_take
    photo, _, kp = person
    w = kp[list(WRISTS)]
    track = np.repeat(w[None], 13, axis=0)
    track[:, 0] += np.linspace(0.0, 1.0, 13)[:, None] * [-10.0, -25.0]
    reach = np.repeat((w + [[5.0, -20.0], [0.0, 0.0]])[None], 6, axis=0)
    torques = np.zeros((4, 14))
    torques[:, 0] = 120.0  # steps 3..6, on the first DoF
    from puba_env.agent import shared_agent
    take = Take(kp, (200, 200), np.concatenate([track, reach]),
                [SegmentSpec("track", 12), SegmentSpec("reach", 6)], "mujoco",
                pushes={t: torques[i] for i, t in enumerate(range(3, 7))},
                dofs=list(shared_agent().dof_names))
    path = save_take(tmp_path / "take.json", take)
    again = read_take(json.loads(path.read_text()))
    np.testing.assert_array_equal(again.trajectory, take.trajectory)
    out = tmp_path / "kp-out.json"
    assert main([str(photo), "--track", str(path), "--save-keypoints", str(out),
                 "-o", str(tmp_path / "take.mp4")]) == 0
    got = np.asarray(json.loads(out.read_text())["trajectory"])
    anim = Animator(None, kp, again.plan(), pushes=again.push_list(), dynamics="mujoco")
    anim.simulate()
    want = np.array([anim.photo_keypoints(t) for t in range(19)])
    assert got.shape == (19, 13, 2)
    np.testing.assert_allclose(got, want, atol=2e-3)  # (the file rounds to 0.001 px)
    plain = Animator(None, kp, again.plan(), dynamics="mujoco")  # the push did something
    plain.simulate()
    assert np.abs(np.array([plain.photo_keypoints(t) for t in range(19)]) - want).max() > 0.5
    # the kept keypoints, drawn again as they are
    frames = tmp_path / "kp.mp4"
    assert main([str(photo), "--motion", str(out), "-o", str(frames)]) == 0
    assert read_video(frames)[0].shape == (19, 200, 200, 3)
    # a take file whose trajectory and segments disagree is refused with the reason
    bad = json.loads(path.read_text())
    bad["take"]["segments"][1]["steps"] = 9
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    capsys.readouterr()
    assert main([str(photo), "--track", str(tmp_path / "bad.json"), "-o", str(tmp_path / "x.mp4")]) == 2
    assert "a take of 21 steps has a trajectory of shape (22, 2, 2)" in capsys.readouterr().err
