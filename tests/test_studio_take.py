"""PUBA Studio's takes: paths drawn for the hands (the Track policy follows them), chained reach
targets, the timeline, the files that keep a take and their replay by `puba-animate`, the world
choice, and bad paths. Browser tests drive Debian's Chromium with Playwright, as
tests/test_studio.py does; the rest step a `StudioSession` without a clock."""

from __future__ import annotations

import base64
import json
import logging
import time
import urllib.request

import cv2
import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.studio.background import running_studio
from puba_render.studio.server import check_command
from puba_render.take import MAX_PATH_POINTS, read_take, resample_path


R, L = K["r_wrist"], K["l_wrist"]


def circle(start: np.ndarray, radius: float, seconds: float, rate: float = 100.0) -> list[list[float]]:
    """A stroke (x, y, ms) round a circle above ``start`` and back to it, drawn in ``seconds``
    at ``rate`` pointer events a second."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / rate)
    a = 2 * np.pi * t / seconds
    c = np.asarray(start, float) + [0.0, -radius]
    return np.stack([c[0] + radius * np.sin(a), c[1] + radius * np.cos(a), 1000 * t], 1).tolist()


# -- without a browser -----------------------------------------------------------------------
def test_a_stroke_is_resampled_to_the_policy_step():
    # 1 s drawn at 100 events a second: 50 steps, the end where the stroke ended
    stroke = np.array(circle([100.0, 200.0], 30.0, 1.0))
    path = resample_path(stroke, start=[100.0, 200.0], max_speed_px=1e4)
    assert path.shape == (51, 2)
    np.testing.assert_allclose(path[-1], stroke[-1, :2], atol=1e-6)
    # twice the speed: half the steps; a flick of 300 px in 20 ms is slowed to the speed cap
    assert len(resample_path(stroke, speed=2.0, max_speed_px=1e4)) == 26
    flick = resample_path(np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 20.0]]), max_speed_px=200.0)
    assert len(flick) - 1 == 75 and np.diff(flick[:, 0]).max() <= 200.0 / 50 + 1e-9
    # thousands of points, times that go backwards, a click with no length
    many = np.array(circle([100.0, 200.0], 30.0, 10.0, rate=500.0))
    assert len(many) > 4000 and len(resample_path(many, max_speed_px=1e4)) == 501
    jumbled = many.copy()
    jumbled[::7, 2] = 0.0
    assert np.all(np.isfinite(resample_path(jumbled, max_speed_px=1e4)))
    assert resample_path(np.array([[5.0, 5.0, 0.0], [5.5, 5.2, 300.0]]), start=[50.0, 50.0]) is None
    with pytest.raises(ValueError, match="at most"):
        resample_path(np.zeros((MAX_PATH_POINTS + 1, 3)))


def test_malformed_path_and_timeline_commands_are_refused():
    ok = check_command({"type": "path", "wrist": "l", "points": [[1, 2, 0], [3, 4, 16.5]]})
    assert ok["points"] == [[1.0, 2.0, 0.0], [3.0, 4.0, 16.5]]
    assert check_command({"type": "seek", "frame": 12.7})["frame"] == 12
    for bad in ({"type": "path", "wrist": "r", "points": []},
                {"type": "path", "wrist": "x", "points": [[1, 2, 3]]},
                {"type": "path", "wrist": "r", "points": [[1, 2]]},
                {"type": "path", "wrist": "r", "points": [[1, float("nan"), 3]]},
                {"type": "path", "wrist": "r", "points": "1,2,3"},
                {"type": "path", "wrist": "r", "points": [[0, 0, 0]] * (MAX_PATH_POINTS + 1)},
                {"type": "chain", "wrist": "r", "x": 1}, {"type": "seek", "frame": "0"},
                {"type": "world", "world": "moon"}, {"type": "speed", "speed": 100}):
        with pytest.raises(ValueError):
            check_command(bad)


@pytest.fixture(scope="module")
def session():
    from puba_render.studio.session import StudioSession, demo_photo
    img, pts = demo_photo(512)
    s = StudioSession(img, pts, {"reach": "pretrained:distilled", "track": "pretrained:distilled"},
                      render=False)
    yield s
    s.close()


def test_bad_paths_change_nothing_or_stay_within_reach(session):
    s = session
    s.reset()
    w = s.fit.photo_keypoints[R]
    with pytest.raises(ValueError):  # a click on the hand: no path, no take
        s.draw_path("r", [[w[0], w[1], 0.0], [w[0] + 0.5, w[1], 100.0]])
    assert s.take is None and "no length" in s.notice
    # off the photo (and far off: 1e308 px) goes to the nearest reachable points, inside it
    s.draw_path("r", [[w[0], w[1], 0], [-400.0, -300.0, 400], [-1e308, 1e308, 800]])
    tr = s.take.trajectory[:, 0]
    assert np.all(np.isfinite(tr)) and tr.min() >= 0 and tr[:, 0].max() <= s.width - 1
    a = s.main  # every point within the arm's reach of the photo's pose: clamping moves none
    canon = a.to_canonical_targets(s.take.trajectory)
    np.testing.assert_allclose(a.reachable(canon, s.fit.canonical), canon, atol=1e-6)
    raw = a.to_canonical_targets(np.array([[-400.0, -300.0], s.fit.photo_keypoints[L]]))
    assert np.linalg.norm(a.reachable(raw, s.fit.canonical) - raw) > 50  # (the stroke was not)
    # the left hand, with no path, holds where it is
    np.testing.assert_allclose(s.take.trajectory[:, 1], s.fit.photo_keypoints[L][None].repeat(len(tr), 0))


def test_the_speed_scales_a_path_and_the_preview_is_what_the_policy_sees(session):
    s = session
    s.reset()
    w = s.fit.photo_keypoints[R]
    stroke = [[w[0], w[1], 0.0], [w[0] - 30.0, w[1] - 40.0, 1000.0]]
    s.draw_path("r", stroke)
    assert s.take.total == 50
    for _ in range(7):
        s.step()
    # the next target and the five after it, where the episode's targets put them
    np.testing.assert_allclose(s.preview()[:, 0], s.take.trajectory[8:14, 0], atol=0.5)
    np.testing.assert_allclose(s.preview()[:, 1], s.take.trajectory[8:14, 1], atol=0.5)
    s.set_speed(2.0)  # the take in play again, twice as fast: half the steps
    assert s.take.total == 25 and s.frame == 0
    s.draw_path("r", stroke)
    assert s.take.total == 25
    s.set_speed(1.0)
    assert s.take.total == 50
    with pytest.raises(ValueError):
        s.set_speed(10.0)


def test_chained_targets_play_in_turn_and_a_take_ends_paused(session):
    s = session
    s.reset()
    a, b = [150.0, 150.0], [330.0, 160.0]
    s.chain_target("r", a)
    s.chain_target("l", b)
    assert [seg.kind for seg in s.take.segments] == ["reach", "reach"] and s.take.total == 100
    frames = []
    while s.playing:
        s.step()
        frames.append(s.keypoints())
    assert s.frame == 100 and len(frames) == 101  # the take ends on its last frame, paused
    assert not s.step() and s.frame == 100
    first, second = s.take.trajectory[50], s.take.trajectory[100]
    np.testing.assert_allclose(second[0], first[0])  # the right hand keeps its target ...
    got = np.asarray(frames)
    gain_r = np.linalg.norm(got[0, R] - first[0]) - np.linalg.norm(got[49, R] - first[0])
    gain_l = np.linalg.norm(got[49, L] - second[1]) - np.linalg.norm(got[99, L] - second[1])
    assert gain_r > 20 and gain_l > 20, (gain_r, gain_l)  # ... while the left one goes for its own


# -- in the browser --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def studio():
    with running_studio() as (url, server):  # the policies puba-animate uses
        yield url, server


def open_page(browser, url):
    page = browser.new_page(viewport={"width": 1200, "height": 1100}, accept_downloads=True)
    page.goto(url)
    page.wait_for_function("window.studio && window.studio.frames >= 3 && window.studio.tab", timeout=20000)
    return page


@pytest.fixture(scope="module")
def shared_page(studio, browser):
    """One tab for the tests (opening one costs seconds on a busy machine)."""
    page = open_page(browser, studio[0])
    yield page
    page.close()


@pytest.fixture()
def page(shared_page):
    """The shared tab, back to the photo, live, one panel of the default world, Draw off."""
    p = shared_page
    p.evaluate("""studio.send({type: 'world', world: 'joint'});
        studio.send({type: 'side_by_side', on: false}); studio.send({type: 'reset'});
        studio.drawing = false; document.getElementById('draw').classList.remove('toggled');
        document.getElementById('side-by-side').classList.remove('toggled');
        studio.take = null;""")
    p.wait_for_function("studio.state.take === null && studio.state.worlds.join() === 'joint' && "
                        "studio.state.mode === 'reach' && studio.state.step < 30", timeout=20000)
    return p


def kp(page, name: str) -> np.ndarray:
    return np.asarray(page.evaluate(f"window.studio.state.keypoints.{name}"), np.float64)


def wait_take(page, frames: int | None = None, timeout: float = 30000):
    """Wait for the take in play to be shown at ``frames`` (default: its end), paused."""
    cond = ("studio.state.take && !studio.state.timeline.playing && "
            + ("studio.state.timeline.frame === studio.state.take.total" if frames is None
               else f"studio.state.timeline.frame === {frames}"))
    page.wait_for_function(cond, timeout=timeout)


def draw_stroke(page, points, hold_ms: float = 0.0):
    """Draw ``points`` (photo px, or (x, y, ms) to draw each at its time) with the mouse in
    Draw mode (a move takes tens of ms, more on a busy machine: without times the stroke's
    own times say how fast it was drawn)."""
    box = page.locator("#overlay").bounding_box()
    page.mouse.move(box["x"] + points[0][0], box["y"] + points[0][1])
    page.mouse.down()
    t0 = time.monotonic()
    for p in points[1:]:
        if len(p) > 2:  # paced: no earlier than its time
            page.wait_for_timeout(max(0.0, p[2] - 1000 * (time.monotonic() - t0)))
        page.mouse.move(box["x"] + p[0], box["y"] + p[1])
        if hold_ms:
            page.wait_for_timeout(hold_ms)
    page.mouse.up()


def frame_image(page) -> np.ndarray:
    url = page.evaluate("document.getElementById('frame').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def fetch(page, url_path: str) -> bytes:
    base = page.url.rstrip("/")
    return urllib.request.urlopen(base + url_path, timeout=60).read()


@pytest.mark.browser
def test_a_drawn_circle_is_tracked_within_8_px(page):
    """The right hand drawn round a circle with the mouse (Draw mode) on the default world
    (the joint-space learned world): the hand follows it at the speed drawn."""
    assert page.evaluate("studio.state.world") == "joint"
    page.click("#draw")
    start = kp(page, "r_wrist")
    # The benchmark's circle (radius 40 px in 3 s), paced by its own times.
    stroke = circle(start, 40.0, 3.0, rate=20.0)
    t0 = time.monotonic()
    draw_stroke(page, stroke)
    drawn_s = time.monotonic() - t0
    page.wait_for_function("studio.state.take !== null", timeout=5000)
    take = page.evaluate("studio.take")
    path = np.asarray(take["paths"]["r"])
    # as long as it took to draw (within the event loop's slack), at one point per step
    assert abs(len(path) / 50 - drawn_s) < 0.35 * drawn_s, (len(path), drawn_s)
    assert page.evaluate("studio.state.preview !== null")  # the policy's preview is shown
    # (the keypoints file holds the whole take, simulated to its end when asked for)
    keys = json.loads(fetch(page, f"/take/{page.evaluate('studio.tab')}/keypoints.json"))
    wrist = np.asarray(keys["trajectory"])[:, R]
    err = np.linalg.norm(wrist[1:] - path[1:], axis=1)
    assert err.mean() <= 8.0, (f"mean wrist error {err.mean():.1f} px (max {err.max():.1f}), "
                               f"drawn in {drawn_s:.2f} s, {len(path)} steps")
    # the left hand, given no path, holds where it was (its targets), as closely
    left = np.asarray(keys["trajectory"])[:, L]
    assert np.linalg.norm(left - left[0], axis=1).mean() <= 8.0


@pytest.mark.browser
def test_an_exported_take_replays_with_puba_animate_within_1_px(page, tmp_path):
    """A path with a push during playback, kept as the --track file and the photo, replayed by
    `puba-animate PHOTO --track FILE`: the same wrist path (and every keypoint) within 1 px."""
    from puba_render.cli import main as animate
    start = kp(page, "r_wrist")
    stroke = circle(start, 35.0, 1.6, rate=60.0)
    page.evaluate("(s) => studio.sendPath('r', s)", stroke)
    page.wait_for_function("studio.state.take !== null && studio.state.timeline.frame > 15", timeout=10000)
    thorax = kp(page, "thorax")
    box = page.locator("#overlay").bounding_box()
    page.mouse.move(box["x"] + thorax[0], box["y"] + thorax[1])
    page.mouse.down()
    page.mouse.move(box["x"] + thorax[0] + 50, box["y"] + thorax[1], steps=3)
    page.wait_for_timeout(250)
    page.mouse.up()
    wait_take(page)
    tab = page.evaluate("studio.tab")
    track = tmp_path / "take.json"
    track.write_bytes(fetch(page, f"/take/{tab}/track.json"))
    photo = tmp_path / "photo.png"
    photo.write_bytes(fetch(page, f"/take/{tab}/photo.png"))
    studio_kp = np.asarray(json.loads(fetch(page, f"/take/{tab}/keypoints.json"))["trajectory"])
    take = read_take(json.loads(track.read_text()))
    assert take.pushes, "the push during playback is part of the take"
    out = tmp_path / "replay.json"
    assert animate([str(photo), "--track", str(track), "--save-keypoints", str(out),
                    "-o", str(tmp_path / "replay.mp4")]) == 0
    replay = np.asarray(json.loads(out.read_text())["trajectory"])
    assert replay.shape == studio_kp.shape
    gap = np.linalg.norm(replay[:, [R, L]] - studio_kp[:, [R, L]], axis=2)
    assert gap.max() <= 1.0, f"the replayed wrists are up to {gap.max():.2f} px off"
    assert np.abs(replay - studio_kp).max() <= 1.0
    # (the push moved the person: without it the replay would not have matched)
    assert max(np.linalg.norm(studio_kp[t, K["thorax"]] - studio_kp[t - 1, K["thorax"]]) for t in take.pushes) > 0.3


@pytest.mark.browser
def test_the_timeline_scrubs_back_to_frame_0_which_is_the_photo(studio, page):
    start = kp(page, "r_wrist")
    page.evaluate("(s) => studio.sendPath('r', s)", [[start[0], start[1], 0], [start[0] - 60, start[1] - 90, 600]])
    wait_take(page)
    moved = frame_image(page)
    assert np.linalg.norm(kp(page, "r_wrist") - start) > 30
    # the scrubber to its start
    page.evaluate("(() => { const s = document.getElementById('scrub'); s.value = s.min;"
                  " s.dispatchEvent(new Event('input')); })()")
    wait_take(page, frames=0)
    page.wait_for_function("studio.log.length && studio.log[studio.log.length - 1].frame === 0", timeout=5000)
    photo = studio[1].person.photo
    shown = frame_image(page)
    assert np.abs(shown.astype(int) - photo).max() <= 1, "frame 0 is not the photo"
    assert np.abs(moved.astype(int) - photo).mean() > 1.0  # (and the last frame was not)
    np.testing.assert_allclose(kp(page, "r_wrist"), start, atol=0.01)
    # play from there: the take plays on through the frames already made, to its end
    page.click("#play")
    page.wait_for_function("studio.state.timeline.playing && studio.state.timeline.frame > 5", timeout=5000)
    wait_take(page)
    page.click("#restart")  # simulated afresh from the start
    page.wait_for_function("studio.state.timeline.playing && studio.state.timeline.frame < 20", timeout=5000)


@pytest.mark.browser
def test_two_tabs_keep_their_own_takes(studio, browser, page):
    a, b = page, open_page(browser, studio[0])
    sa, sb = kp(a, "r_wrist"), kp(b, "l_wrist")
    a.evaluate("(s) => studio.sendPath('r', s)", [[sa[0], sa[1], 0], [sa[0] - 50, sa[1] - 100, 800]])
    b.click("#draw")
    draw_stroke(b, [[sb[0], sb[1]], [sb[0] + 20, sb[1] - 30], [sb[0] + 40, sb[1] - 60], [sb[0] + 50, sb[1] - 80]])
    for page in (a, b):
        page.wait_for_function("studio.take !== null", timeout=10000)
    ta, tb = a.evaluate("studio.take"), b.evaluate("studio.take")
    assert set(ta["paths"]) == {"r"} and set(tb["paths"]) == {"l"} and ta["id"] != tb["id"]
    # each tab's take, to its end: only its own hand went
    ka = np.asarray(json.loads(fetch(a, f"/take/{a.evaluate('studio.tab')}/keypoints.json"))["trajectory"])
    kb = np.asarray(json.loads(fetch(b, f"/take/{b.evaluate('studio.tab')}/keypoints.json"))["trajectory"])
    assert np.linalg.norm(ka[-1, R] - ka[0, R]) > 40 and np.linalg.norm(ka[-1, L] - ka[0, L]) < 8
    assert np.linalg.norm(kb[-1, L] - kb[0, L]) > 30 and np.linalg.norm(kb[-1, R] - kb[0, R]) < 8
    b.close()


@pytest.mark.browser
def test_worlds_are_chosen_on_the_page_and_named_on_their_panels(page):
    names = lambda: page.evaluate(  # noqa: E731
        "Array.from(document.querySelectorAll('.panel-name')).map(e => e.textContent)")
    assert names() == ["joint-space world"]
    page.select_option("#world", "learned")
    page.wait_for_function("studio.state.world === 'learned'", timeout=10000)
    page.click("#side-by-side")
    page.wait_for_function("studio.state.worlds.length === 2 && document.getElementById('frame').width === 1024",
                           timeout=10000)
    assert page.evaluate("studio.state.worlds") == ["learned", "mujoco"]
    page.wait_for_function("document.querySelectorAll('.panel-name').length === 2", timeout=5000)
    assert names() == ["learned 2D model", "MuJoCo physics"]
    # a path plays on both panels
    s = kp(page, "r_wrist")
    page.evaluate("(p) => studio.sendPath('r', p)", [[s[0], s[1], 0], [s[0] - 40, s[1] - 80, 600]])
    wait_take(page)
    for world in ("learned", "mujoco"):
        w = np.asarray(page.evaluate(f"studio.state.panels.{world}.r_wrist"))
        assert w[1] < s[1] - 30, (world, w, s)
    page.select_option("#world", "mujoco")
    page.wait_for_function("studio.state.worlds.join() === 'mujoco,joint'", timeout=10000)


@pytest.mark.browser
def test_shift_clicks_chain_reach_targets(page):
    box = page.locator("#overlay").bounding_box()
    r0 = kp(page, "r_wrist")
    page.keyboard.down("Shift")
    for x, y in ((150, 150), (360, 170)):
        page.mouse.click(box["x"] + x, box["y"] + y)
        page.wait_for_timeout(100)
    page.keyboard.up("Shift")
    page.wait_for_function("studio.take && studio.take.chain.length === 2", timeout=5000)
    assert page.evaluate("studio.state.take.segments") == [["reach", 50], ["reach", 50]]
    chain = page.evaluate("studio.take.chain")
    # the nearer hand each time: the right wrist (image left) for the first, the left for the
    # second, which keeps the right hand's target while it reaches
    assert chain[1][0] == chain[0][0] and chain[1][1] != chain[0][1]
    assert chain[0][0][1] < r0[1] - 20  # (the right hand's target is above where it was)


@pytest.mark.browser
def test_bad_paths_from_the_page_break_nothing(page, caplog):
    caplog.set_level(logging.WARNING, logger="puba.studio")
    s = kp(page, "r_wrist")
    # thousands of points (drawn fast: 4 s of them in 40 ms) and off the photo
    many = [[s[0] - 300 * np.sin(i / 800), s[1] - 500 * (i / 5000), i / 125] for i in range(5000)]
    page.evaluate("(p) => studio.sendPath('r', p)", many)
    page.wait_for_function("studio.state.take !== null", timeout=10000)
    path = np.asarray(page.evaluate("studio.take.paths.r"))
    assert path.min() >= 0 and path[:, 0].max() <= 511 and path[:, 1].max() <= 511
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() < 12.0  # slowed to a hand's pace
    # a zero-length path and malformed ones: a message, the take goes on
    tid = page.evaluate("studio.state.take.id")
    page.evaluate("(p) => studio.sendPath('l', p)", [[100, 100, 0], [100.4, 100, 50]])
    page.wait_for_function("document.getElementById('message').textContent.includes('no length')", timeout=5000)
    before = page.evaluate("studio.frames")
    page.evaluate("""studio.ws.send(JSON.stringify({type: 'path', wrist: 'r', points: [[1, 2]]}));
        studio.ws.send(JSON.stringify({type: 'path', wrist: 'r', points: [[NaN, 2, 3]]}));
        studio.ws.send(JSON.stringify({type: 'seek', frame: 'x'}))""")
    page.wait_for_function(f"studio.frames > {before + 5}", timeout=5000)
    assert page.evaluate("studio.state.take.id") == tid
    assert any("malformed" in r.getMessage() for r in caplog.records if r.name == "puba.studio")
