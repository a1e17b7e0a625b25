"""PUBA Studio in a headless browser: frames per second and pointer-to-frame latency.

    python benchmarks/bench_studio.py [--seconds 3] [--repeats 5] [--trials 12] [--screenshot PNG]

Starts the studio on a free localhost port with the built-in person, opens it in Debian's
headless Chromium (Playwright, /usr/bin/chromium) and measures, as the page sees it:

- frames/s drawn at 512x512 for one tab (held still, while the right hand is dragged in
  circles, and while the chest is pushed), for the learned | MuJoCo side-by-side view (1024x512), and per tab with 3 tabs
  open: median over ``--repeats`` windows of ``--seconds``;
- latency from a pointer move (the page's pointer handler sending the new target) to the first
  drawn frame that reacts: the first frame whose state carries the new target, and the first
  whose right wrist has moved 1 px from where it was: medians over ``--trials`` moves (and,
  for the second, over half as many with 3 tabs open).

Figures are printed next to the issue's targets (>= 25 frames/s, <= 100 ms).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from puba_render.studio.background import CHROMIUM, CHROMIUM_ARGS, running_studio

FPS_TARGET = 25.0
LATENCY_TARGET_MS = 100.0


def open_page(browser, url):
    page = browser.new_page(viewport={"width": 1300, "height": 1000})
    page.goto(url, timeout=60000)
    page.wait_for_function("window.studio && window.studio.frames >= 5", timeout=60000)
    return page


def frames_per_second(pages, seconds: float, during=None) -> list[float]:
    before = [p.evaluate("studio.frames") for p in pages]
    t0 = time.monotonic()
    if during is not None:
        during(seconds)
    else:
        time.sleep(seconds)
    dt = time.monotonic() - t0
    return [(p.evaluate("studio.frames") - b) / dt for p, b in zip(pages, before)]


def circle_drag(page):
    """A function that drags the right hand in circles for the given seconds."""
    def run(seconds: float) -> None:
        box = page.locator("#overlay").bounding_box()
        w = page.evaluate("studio.state.keypoints.r_wrist")
        centre = np.array(w) + [-30.0, -70.0]
        page.mouse.move(box["x"] + w[0], box["y"] + w[1])
        page.mouse.down()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            a = 2 * np.pi * (time.monotonic() - t0)
            p = centre + 45 * np.array([np.cos(a), np.sin(a)])
            page.mouse.move(box["x"] + p[0], box["y"] + p[1])
            time.sleep(0.02)
        page.mouse.up()
    return run


def push_drag(page):
    """A function that holds a push on the chest, swinging left and right, for the given
    seconds."""
    def run(seconds: float) -> None:
        box = page.locator("#overlay").bounding_box()
        th = np.array(page.evaluate("studio.state.keypoints.thorax"))
        page.mouse.move(box["x"] + th[0], box["y"] + th[1])
        page.mouse.down()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            p = th + [60.0 * np.sin(2 * np.pi * 0.5 * (time.monotonic() - t0)), 0.0]
            page.mouse.move(box["x"] + p[0], box["y"] + p[1])
            time.sleep(0.02)
        page.mouse.up()
    return run


def latency_trial(page, offset) -> tuple[float, float]:
    """(ms to the first drawn frame stepped with the new target, ms to the first drawn frame
    whose right wrist moved 1 px)."""
    box = page.locator("#overlay").bounding_box()
    w = np.array(page.evaluate("studio.state.keypoints.r_wrist"))
    page.mouse.move(box["x"] + w[0], box["y"] + w[1])
    page.mouse.down()
    page.evaluate("studio.sent.length = 0")
    target = w + offset
    page.mouse.move(box["x"] + target[0], box["y"] + target[1])
    page.wait_for_timeout(400)
    page.mouse.up()
    # The page's log: when each frame was drawn (performance.now) and its right wrist.
    res = page.evaluate("""(tx) => {
        const sent = studio.sent.filter(s => s.type === 'target');
        if (!sent.length) return null;  // the press missed the handle (the hand was moving)
        const t = sent[sent.length - 1].t;
        return {t, frames: studio.log.filter(f => f.t > t)};
    }""", target.tolist())
    if res is None:
        return np.nan, np.nan
    t_send = res["t"]
    frames = res["frames"]
    react = next((f["t"] for f in frames if np.linalg.norm(np.array(f["r_wrist"]) - w) > 1.0), np.nan)
    applied = next((f["t"] for f in frames if np.linalg.norm(np.array(f["r_target"]) - target) < 1.0), np.nan)
    return applied - t_send, react - t_send


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="length of each frame-rate window in seconds (default 3)")
    p.add_argument("--repeats", type=int, default=5, help="frame-rate windows; the median is printed (default 5)")
    p.add_argument("--trials", type=int, default=12, help="pointer-to-frame latency trials (default 12)")
    p.add_argument("--screenshot", type=Path, help="also save a screenshot of the page here")
    args = p.parse_args()
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"needs {CHROMIUM}: apt-get install chromium")
    from playwright.sync_api import sync_playwright

    rows = []
    with running_studio() as (url, _), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = open_page(browser, url)
        time.sleep(1.0)
        still = [frames_per_second([page], args.seconds)[0] for _ in range(args.repeats)]
        rows.append(("frames/s, 1 tab, held still", statistics.median(still), FPS_TARGET, ">="))
        moving = [frames_per_second([page], args.seconds, circle_drag(page))[0] for _ in range(args.repeats)]
        rows.append(("frames/s, 1 tab, hand dragged", statistics.median(moving), FPS_TARGET, ">="))
        pushed = [frames_per_second([page], args.seconds, push_drag(page))[0] for _ in range(args.repeats)]
        rows.append(("frames/s, 1 tab, chest pushed", statistics.median(pushed), FPS_TARGET, ">="))

        first, react = [], []
        for i in range(args.trials):
            page.click("#reset")
            page.wait_for_timeout(600)
            off = np.array([-50.0, -80.0]) if i % 2 == 0 else np.array([40.0, -60.0])
            a, b = latency_trial(page, off)
            first.append(a)
            react.append(b)
        rows.append(("latency ms, pointer -> frame with new target", float(np.nanmedian(first)), LATENCY_TARGET_MS, "<="))
        rows.append(("latency ms, pointer -> wrist moved 1 px", float(np.nanmedian(react)), LATENCY_TARGET_MS, "<="))

        if args.screenshot is not None:
            page.click("#reset")
            w = np.array(page.evaluate("studio.state.keypoints.r_wrist"))
            box = page.locator("#overlay").bounding_box()
            page.mouse.move(box["x"] + w[0], box["y"] + w[1])
            page.mouse.down()
            page.mouse.move(box["x"] + w[0] - 70, box["y"] + w[1] - 150, steps=8)
            page.wait_for_timeout(900)
            page.screenshot(path=str(args.screenshot), clip={"x": 0, "y": 0, "width": 800, "height": 820})
            page.mouse.up()
            print(f"screenshot: {args.screenshot}")

        page.click("#side-by-side")
        page.wait_for_function("studio.state.side_by_side", timeout=10000)
        time.sleep(1.0)
        sbs = [frames_per_second([page], args.seconds)[0] for _ in range(args.repeats)]
        rows.append(("frames/s, learned | MuJoCo side by side", statistics.median(sbs), FPS_TARGET, ">="))
        page.click("#side-by-side")

        pages = [page, open_page(browser, url), open_page(browser, url)]
        time.sleep(1.0)
        three = [frames_per_second(pages, args.seconds) for _ in range(args.repeats)]
        per_tab = [statistics.median(run[i] for run in three) for i in range(3)]
        rows.append(("frames/s per tab, 3 tabs (slowest tab)", min(per_tab), None, ""))
        busy = []
        for i in range(max(3, args.trials // 2)):
            page.click("#reset")
            page.wait_for_timeout(600)
            busy.append(latency_trial(page, np.array([-50.0, -80.0]) if i % 2 == 0 else np.array([40.0, -60.0]))[1])
        rows.append(("latency ms, wrist moved 1 px, 3 tabs open", float(np.nanmedian(busy)), LATENCY_TARGET_MS, "<="))
        browser.close()

    print(f"\nPUBA Studio, headless Chromium, {args.repeats} x {args.seconds:g} s windows, "
          f"{args.trials} latency trials (medians)")
    missed = int(np.isnan(first).sum() + np.isnan(busy).sum())
    if missed:
        print(f"({missed} latency trials missed the handle and are left out)")
    print(f"{'measure':44s} {'measured':>9s} {'target':>9s}  ratio")
    for name, value, target, sense in rows:
        if target is None:
            print(f"{name:44s} {value:9.1f} {'-':>9s}")
        else:
            ratio = value / target
            print(f"{name:44s} {value:9.1f} {sense + format(target, 'g'):>9s}  {ratio:5.2f}")


if __name__ == "__main__":
    main()
