"""PUBA Studio's takes: how well a drawn path is tracked, how exactly its file replays, and how
fast the page plays it.

    python benchmarks/studio_take.py [--trials 8] [--seconds 3] [--screenshot PNG] [--no-browser]

Measured on the built-in person at 512 px:

- **tracking**: a circle of radius 40 px above the right wrist, drawn in 3 s (100 pointer
  events a second), played as a take in each world (`StudioSession.draw_path`, stepped without
  a clock): the mean and largest distance (photo px) from the right wrist to the path, and the
  left hand's mean drift from where it holds;
- **replay**: that take (with a push from step 20 to 30 as the paper's figure has it, held
  on the thorax) saved as its --track file and the photo, replayed by `puba-animate PHOTO
  --track FILE --save-keypoints`: the largest wrist and keypoint gap to the studio's frames;
- **the server's work per frame** (step, render at 512x512, state, JPEG), without a browser:
  while a take tracks the circle, and live while a hand is dragged, for comparison;
- **in Debian's headless Chromium** (Playwright, /usr/bin/chromium): frames/s drawn while a
  take tracks a path, one tab at 512x512 and side by side with MuJoCo (1024x512), median over
  windows of ``--seconds``; and the latency from the end of a drawn path (the page sending
  it) to the first drawn frame of the take, and to its first moving frame (frame >= 1):
  medians over ``--trials``.

Figures are printed next to the issue's targets (<= 8 px, <= 1 px, >= 25 frames/s, <= 100 ms).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.studio.session import WORLDS, StudioSession, demo_photo

R, L = K["r_wrist"], K["l_wrist"]
ERROR_TARGET_PX = 8.0
REPLAY_TARGET_PX = 1.0
FPS_TARGET = 25.0
LATENCY_TARGET_MS = 100.0
POLICIES = {"reach": "pretrained:distilled", "track": "pretrained:distilled"}


def circle(start, radius: float = 40.0, seconds: float = 3.0, rate: float = 100.0) -> np.ndarray:
    """A stroke (x, y, ms) round a circle above ``start``, from it and back to it."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / rate)
    a = 2 * np.pi * t / seconds
    c = np.asarray(start, float) + [0.0, -radius]
    return np.stack([c[0] + radius * np.sin(a), c[1] + radius * np.cos(a), 1000 * t], 1)


def play(s: StudioSession, push: tuple[int, int] | None = None) -> np.ndarray:
    """Play the session's take to its end (pushing the thorax 40 px right over the frames
    ``push`` gives); its keypoints as its keypoints file holds them."""
    while s.playing:
        if push is not None and s.frame == push[0]:
            s.start_push(s.keypoints()[K["thorax"]])
            s.drag_push([40.0, 0.0])
        if push is not None and s.frame == push[1]:
            s.end_push()
        s.step()
    return s.take_keypoints()


def tracking(world: str) -> tuple[float, float, float]:
    img, pts = demo_photo(512)
    s = StudioSession(img, pts, dict(POLICIES), render=False, world=world)
    try:
        s.draw_path("r", circle(s.fit.photo_keypoints[R]))
        kp = play(s)
        path = s.take.trajectory
        err = np.linalg.norm(kp[1:, R] - path[1:, 0], axis=1)
        drift = np.linalg.norm(kp[:, L] - path[:, 1], axis=1)
        return float(err.mean()), float(err.max()), float(drift.mean())
    finally:
        s.close()


def replay(world: str) -> tuple[float, float]:
    """(largest wrist gap, largest keypoint gap) px between a take and its replay."""
    import cv2
    from puba_render.cli import main as animate
    from puba_render.take import save_take
    img, pts = demo_photo(512)
    s = StudioSession(img, pts, dict(POLICIES), render=False, world=world)
    try:
        s.draw_path("r", circle(s.fit.photo_keypoints[R]))
        kp = play(s, push=(20, 30))
        with tempfile.TemporaryDirectory() as tmp:
            photo, track, out = Path(tmp, "photo.png"), Path(tmp, "take.json"), Path(tmp, "kp.json")
            cv2.imwrite(str(photo), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            save_take(track, s.take_file())
            rc = animate([str(photo), "--track", str(track), "--save-keypoints", str(out),
                          "-o", str(Path(tmp, "replay.mp4"))])
            if rc != 0:
                raise SystemExit(f"puba-animate failed ({rc})")
            again = np.asarray(json.loads(out.read_text())["trajectory"])
        kp = np.round(kp, 3)  # (as the keypoints file holds them)
        wrists = float(np.linalg.norm(again[:, [R, L]] - kp[:, [R, L]], axis=2).max())
        return wrists, float(np.abs(again - kp).max())
    finally:
        s.close()


def frame_cost(world: str, frames: int = 100) -> tuple[float, float]:
    """Milliseconds of the server's work per frame (step, render, state, JPEG), without a
    browser: (while a take tracks the circle, while a hand is dragged live in circles)."""
    import cv2
    img, pts = demo_photo(512)
    s = StudioSession(img, pts, dict(POLICIES), world=world)
    try:
        s.warm()
        w = s.fit.photo_keypoints[R]

        def frame() -> None:
            s.step()
            cv2.imencode(".jpg", s.render())
            s.state()

        s.draw_path("r", circle(w, 40.0, 2.0 * frames / 50))
        t0 = time.perf_counter()
        for _ in range(frames):
            frame()
        take = (time.perf_counter() - t0) / frames * 1e3
        s.reset()
        t0 = time.perf_counter()
        for i in range(frames):
            a = 2 * np.pi * i / 50
            s.set_target("r", w + [-30.0, -70.0] + 45 * np.array([np.cos(a), np.sin(a)]))
            frame()
        return take, (time.perf_counter() - t0) / frames * 1e3
    finally:
        s.close()


def browser_figures(seconds: float, trials: int, screenshot: Path | None) -> list[tuple]:
    from playwright.sync_api import sync_playwright

    from puba_render.studio.background import CHROMIUM, CHROMIUM_ARGS, running_studio
    rows = []
    with running_studio() as (url, _), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1300, "height": 1100})
        page.goto(url, timeout=60000)
        page.wait_for_function("window.studio && window.studio.frames >= 5", timeout=60000)
        time.sleep(1.0)
        start = np.asarray(page.evaluate("studio.state.keypoints.r_wrist"))
        long = circle(start, 40.0, 3.0 * seconds + 2.0).tolist()

        def fps_while_tracking(repeats: int = 3) -> float:
            page.evaluate("(s) => studio.sendPath('r', s)", long)
            page.wait_for_function("studio.state.take && studio.state.timeline.frame > 10", timeout=20000)
            got = []
            for _ in range(repeats):
                n0, t0 = page.evaluate("studio.frames"), time.monotonic()
                time.sleep(seconds * 0.9)
                got.append((page.evaluate("studio.frames") - n0) / (time.monotonic() - t0))
            return statistics.median(got)

        rows.append(("frames/s while tracking, 1 tab, 512x512", fps_while_tracking(), FPS_TARGET, ">="))
        rows.append(("  frames/s live, the hand dragged (the same machine, now)", live_drag_fps(page, seconds),
                     None, ""))
        first, moving = [], []
        stroke = circle(start, 30.0, 1.0).tolist()
        for _ in range(trials):
            tid = page.evaluate("studio.state.take ? studio.state.take.id : 0")
            page.evaluate("(s) => studio.sendPath('r', s)", stroke)
            page.wait_for_function(f"studio.state.take && studio.state.take.id !== {tid} && "
                                   "studio.state.timeline.frame >= 3", timeout=20000)
            res = page.evaluate(f"""(() => {{
                const t = studio.pathSent;
                const fs = studio.log.filter(f => f.t > t && f.take !== null && f.take !== {tid});
                return [fs.length ? fs[0].t - t : null,
                        (fs.find(f => f.frame >= 1) || {{t: null}}).t - t];
            }})()""")
            first.append(res[0])
            moving.append(res[1])
            page.wait_for_timeout(300)
        rows.append(("latency ms, end of a drawn path -> first frame of its take",
                     statistics.median(first), LATENCY_TARGET_MS, "<="))
        rows.append(("latency ms, end of a drawn path -> first moving frame",
                     statistics.median(moving), LATENCY_TARGET_MS, "<="))
        page.click("#side-by-side")
        page.wait_for_function("document.getElementById('frame').width === 1024", timeout=20000)
        time.sleep(1.0)
        rows.append(("frames/s while tracking, side by side with MuJoCo (1024x512)",
                     fps_while_tracking(), FPS_TARGET, ">="))
        if screenshot is not None:
            take_screenshot(page, screenshot)
        browser.close()
    return rows


def live_drag_fps(page, seconds: float) -> float:
    """Frames/s of the live person, the right hand dragged in circles (as bench_studio.py
    measures it): the machine's pace for comparison."""
    page.click("#reset")
    page.wait_for_function("studio.state.mode === 'reach'", timeout=20000)
    time.sleep(0.5)
    box = page.locator("#overlay").bounding_box()
    w = np.asarray(page.evaluate("studio.state.keypoints.r_wrist"))
    page.mouse.move(box["x"] + w[0], box["y"] + w[1])
    page.mouse.down()
    n0, t0 = page.evaluate("studio.frames"), time.monotonic()
    while time.monotonic() - t0 < seconds:
        a = 2 * np.pi * (time.monotonic() - t0)
        p = w + [-30.0, -70.0] + 45 * np.array([np.cos(a), np.sin(a)])
        page.mouse.move(box["x"] + p[0], box["y"] + p[1])
        time.sleep(0.02)
    fps = (page.evaluate("studio.frames") - n0) / (time.monotonic() - t0)
    page.mouse.up()
    return fps


def take_screenshot(page, path: Path) -> None:
    """The page with a path drawn for each hand, partway through its take."""
    page.click("#side-by-side")  # one panel
    page.wait_for_function("document.getElementById('frame').width === 512", timeout=20000)
    time.sleep(0.5)
    r = np.asarray(page.evaluate("studio.state.keypoints.r_wrist"))
    lw = np.asarray(page.evaluate("studio.state.keypoints.l_wrist"))
    t = np.linspace(0, 1, 120)
    right = np.stack([r[0] - 40 * np.sin(np.pi * t) - 30 * t, r[1] - 150 * t, 3000 * t], 1)
    left = np.stack([lw[0] + 50 * np.sin(2 * np.pi * t), lw[1] - 110 * t, 3000 * t], 1)
    page.evaluate("(s) => studio.sendPath('r', s)", right.tolist())
    page.wait_for_function("studio.state.take !== null", timeout=20000)
    tid = page.evaluate("studio.state.take.id")
    page.evaluate("(s) => studio.sendPath('l', s)", left.tolist())
    page.wait_for_function(f"studio.state.take.id !== {tid} && studio.state.timeline.frame >= 90", timeout=20000)
    page.click("#play")  # paused there, as a still
    page.wait_for_function("!studio.state.timeline.playing", timeout=5000)
    time.sleep(0.3)
    box = page.locator("#stage").bounding_box()
    tl = page.locator("#timeline").bounding_box()
    label = page.locator("#time").bounding_box()
    page.screenshot(path=str(path), clip={"x": box["x"], "y": box["y"],
                                          "width": max(box["width"], label["x"] + label["width"] - box["x"]),
                                          "height": tl["y"] + tl["height"] - box["y"]})
    print(f"wrote {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="length of the browser's playback window in seconds (default 3)")
    p.add_argument("--trials", type=int, default=8, help="browser playback trials (default 8)")
    p.add_argument("--screenshot", type=Path, help="also save a picture of a path being tracked here")
    p.add_argument("--no-browser", action="store_true", help="only the figures without a browser")
    p.add_argument("--worlds", nargs="*", default=list(WORLDS),
                   help="worlds the take is played in (default: " + " ".join(WORLDS) + ")")
    args = p.parse_args()
    from puba_render.cli import _one_torch_thread
    _one_torch_thread()
    rows = []
    for w in args.worlds:
        mean, worst, drift = tracking(w)
        rows.append((f"circle tracked, mean wrist error px ({w})", mean, ERROR_TARGET_PX, "<="))
        rows.append((f"  largest error px / other hand's mean drift px ({w})", f"{worst:.1f} / {drift:.1f}", None, ""))
    for w in args.worlds:
        wrists, every = replay(w)
        rows.append((f"replay by puba-animate --track, largest wrist gap px ({w})", wrists, REPLAY_TARGET_PX, "<="))
        rows.append((f"  largest keypoint gap px ({w})", every, None, ""))
    for w in args.worlds:
        take, live = frame_cost(w)
        rows.append((f"server work per frame ms, take tracking / live drag ({w})", f"{take:.1f} / {live:.1f}",
                     None, ""))
    if not args.no_browser:
        rows += browser_figures(args.seconds, args.trials, args.screenshot)
    width = max(len(r[0]) for r in rows)
    for name, value, target, sense in rows:
        shown = value if isinstance(value, str) else f"{value:8.2f}"
        goal = "" if target is None else f"   target {sense} {target:g}"
        print(f"{name:<{width}}  {shown}{goal}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
