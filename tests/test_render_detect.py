import sys

import numpy as np
import pytest

from puba_render import detect


def test_missing_mediapipe_gives_install_steps(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    assert detect.detector_available() is False
    with pytest.raises(detect.DetectorUnavailableError) as e:
        detect.detect_keypoints(np.zeros((64, 64, 3), np.uint8))
    msg = str(e.value)
    assert "pip install --no-deps mediapipe==0.10.21" in msg
    assert ".[detect]" in msg and "puba_render.install_detector" in msg
    assert isinstance(e.value, ImportError)


def test_importing_the_package_does_not_import_mediapipe():
    import puba_render.detect  # noqa: F401

    assert "mediapipe" not in sys.modules or sys.modules["mediapipe"] is None


def test_bad_image_is_rejected_before_import():
    with pytest.raises(ValueError, match="RGB uint8"):
        detect.detect_keypoints(np.zeros((64, 64), np.uint8))


@pytest.mark.detector
def test_detect_pose_on_the_demo_person():
    from puba_render.demo_person import demo_person
    from puba_render.detect import detect_pose
    photo, truth = demo_person(384)
    kp, conf = detect_pose(photo)
    assert kp.shape == (13, 2) and conf.shape == (13,)
    assert np.nanmean(np.linalg.norm(kp - truth, axis=1)) < 25


def test_detector_installer_dry_run_lists_the_extra(capsys):
    from puba_render.install_detector import detect_requirements, main
    reqs = detect_requirements()
    assert any(r.startswith("protobuf") and "<5" in r for r in reqs)
    assert not any(r.startswith("mediapipe") for r in reqs)  # installed apart, without deps
    assert main(["--dry-run"]) == 0
    out = capsys.readouterr().out
    first, second = [line for line in out.splitlines() if line.startswith("+ ")]
    assert " -c " in first and "protobuf" in first  # the extra, with numpy held by a constraint
    assert second.endswith("--no-deps mediapipe==0.10.21")


@pytest.mark.detector
def test_mediapipe_segmenter_finds_the_person_in_a_real_photo():
    """segmenter="mediapipe": the selfie segmenter that ships inside the wheel, offline."""
    import json
    from pathlib import Path

    skimage_data = pytest.importorskip("skimage.data")
    from puba_render.fit import fit_body
    from puba_render.photo import PhotoAnimator
    from puba_render.pose_io import parse_pose
    from puba_render.segment import PART_LABEL

    photo = skimage_data.astronaut()
    kp, conf = parse_pose(json.loads((Path(__file__).parent / "data" / "astronaut_coco17.json").read_text()))
    fit = fit_body(kp, conf)
    anim = PhotoAnimator(photo, fit.photo_keypoints, textured=fit.given, segmenter="mediapipe")
    labels = anim.segmentation.labels
    face = fit.photo_keypoints[5].round().astype(int)  # the nose
    assert labels[face[1], face[0]] == PART_LABEL["head"]
    assert (labels == PART_LABEL["torso"]).sum() > 0.05 * labels.size
    assert (labels[:40, :60] == 0).all()  # the flag's corner is scene
    np.testing.assert_array_equal(anim.render(fit.photo_keypoints), photo)
