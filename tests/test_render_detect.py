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
    assert "protobuf<5" in msg and "absl-py" in msg
    assert isinstance(e.value, ImportError)


def test_importing_the_package_does_not_import_mediapipe():
    import puba_render.detect  # noqa: F401

    assert "mediapipe" not in sys.modules or sys.modules["mediapipe"] is None


def test_bad_image_is_rejected_before_import():
    with pytest.raises(ValueError, match="RGB uint8"):
        detect.detect_keypoints(np.zeros((64, 64), np.uint8))
