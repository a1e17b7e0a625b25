import numpy as np
import pytest

from puba_render.demo_person import rest_keypoints
from puba_render.mapping import PELVIS, PoseMapping, body_size, retarget


@pytest.fixture(scope="module")
def rest():
    return rest_keypoints()


def test_fit_recovers_a_known_4dof_map_and_round_trips(rest):
    true = PoseMapping(0.4, 0.35, 20.0, -7.5)
    photo = true.to_photo(rest)
    fit = PoseMapping.fit(photo, rest)
    np.testing.assert_allclose([fit.scale_x, fit.scale_y, fit.translation_x, fit.translation_y],
                               [0.4, 0.35, 20.0, -7.5], atol=1e-9)
    np.testing.assert_allclose(fit.to_canonical(photo), rest, atol=1e-9)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-500, 1500, size=(40, 13, 2))
    np.testing.assert_allclose(fit.to_photo(fit.to_canonical(pts)), pts, atol=1e-9)
    inv = fit.inverse()
    np.testing.assert_allclose(inv.to_canonical(rest), fit.to_photo(rest), atol=1e-9)


def test_fit_on_torso_ignores_raised_arms(rest):
    true = PoseMapping(0.5, 0.5, 3.0, 4.0)
    photo = true.to_photo(rest)
    photo[[8, 9, 11, 12]] -= [0, 80]  # arms up in the photo
    fit = PoseMapping.fit(photo, rest)
    assert fit.scale_x == pytest.approx(0.5) and fit.scale_y == pytest.approx(0.5)
    all_pts = PoseMapping.fit(photo, rest, indices=None)
    assert abs(all_pts.scale_y - 0.5) > 0.05


def test_fit_uniform_and_errors(rest):
    photo = PoseMapping(2.0, 2.0, 0, 0).to_photo(rest)
    fit = PoseMapping.fit(photo, rest, uniform=True)
    assert fit.scale_x == fit.scale_y == pytest.approx(2.0)
    mirrored = photo.copy()
    mirrored[:, 0] *= -1
    with pytest.raises(ValueError, match="mirrored"):
        PoseMapping.fit(mirrored, rest)
    with pytest.raises(ValueError, match="positive"):
        PoseMapping(0.0, 1.0, 0, 0)
    bad = photo.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        PoseMapping.fit(bad, rest)


def test_retarget_aligns_pelvis_and_scale(rest):
    rng = np.random.default_rng(1)
    seq = rest[None] + rng.normal(0, 3, size=(20, 13, 2))
    seq[:, :3] = rest[:3]
    target = rest * 2.5 + [100, 40]
    out = retarget(seq, target)
    np.testing.assert_allclose(out[0, PELVIS], target[PELVIS])
    assert body_size(out[0]) == pytest.approx(body_size(target))
    # Motion is scaled, not otherwise changed: offsets grow by the size ratio.
    ratio = body_size(target) / body_size(seq[0])
    assert ratio == pytest.approx(2.5, rel=0.05)
    np.testing.assert_allclose(out[5] - out[0], ratio * (seq[5] - seq[0]), rtol=1e-9, atol=1e-9)
    # A clean source pose gives exactly the photo-to-photo scale.
    np.testing.assert_allclose(retarget(rest[None], target)[0], target, atol=1e-9)
