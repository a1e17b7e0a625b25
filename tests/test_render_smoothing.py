import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from puba_render.smoothing import PAPER_WINDOW, moving_average, smooth_keypoints


def test_constant_sequence_stays_constant():
    seq = np.full((50, 13, 2), 123.25)
    np.testing.assert_allclose(smooth_keypoints(seq), seq, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    T=st.integers(1, 80),
    slope=st.floats(-20, 20),
    offset=st.floats(-300, 300),
    window=st.sampled_from([1, 3, 5, 11, 21]),
)
def test_linear_ramp_is_reproduced_exactly(T, slope, offset, window):
    t = np.arange(T, dtype=np.float64)
    seq = (offset + slope * t)[:, None, None] * np.ones((1, 13, 2))
    out = moving_average(seq, window)
    np.testing.assert_allclose(out, seq, rtol=0, atol=1e-9)


def test_endpoints_are_preserved_and_no_lag():
    rng = np.random.default_rng(0)
    seq = rng.normal(size=(50, 13, 2)) * 5 + 100
    out = smooth_keypoints(seq)
    np.testing.assert_array_equal(out[0], seq[0])
    np.testing.assert_array_equal(out[-1], seq[-1])
    # No lag: a symmetric bump stays centred where it was.
    t = np.arange(51)
    bump = np.exp(-0.5 * ((t - 25) / 4.0) ** 2)[:, None, None] * np.ones((1, 1, 2))
    assert int(np.argmax(moving_average(bump)[:, 0, 0])) == 25


def test_noise_variance_drops_by_about_the_window():
    rng = np.random.default_rng(1)
    noise = rng.normal(size=(2000, 13, 2))
    out = moving_average(noise, PAPER_WINDOW)
    inner = out[PAPER_WINDOW:-PAPER_WINDOW]
    ratio = inner.var() / noise.var()
    assert abs(ratio - 1 / PAPER_WINDOW) < 0.02
    # Near the ends the windows shrink but still average: variance never grows.
    assert out[1].var() < noise[1].var()


def test_fixed_keypoints_untouched_and_bad_input():
    rng = np.random.default_rng(2)
    seq = rng.normal(size=(30, 13, 2))
    out = smooth_keypoints(seq, fixed=(0, 1, 2))
    np.testing.assert_array_equal(out[:, :3], seq[:, :3])
    assert not np.allclose(out[5, 5:], seq[5, 5:])
    with pytest.raises(ValueError, match="odd"):
        moving_average(seq, 10)
    with pytest.raises(ValueError, match="NaN"):
        moving_average(np.array([1.0, np.nan, 2.0]))
    with pytest.raises(ValueError, match="shape"):
        smooth_keypoints(np.zeros((5, 13)))
    assert moving_average(seq[:1]).shape == (1, 13, 2)
