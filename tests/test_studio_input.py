"""The studio server against bad input over a real socket: every WebSocket field at ±1e308,
NaN or infinity, and the upload's keypoints messages and person mask. No browser needed."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import struct

import aiohttp
import cv2
import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.studio import server as studio_server
from puba_render.studio.background import running_studio
from puba_render.studio.uploads import UploadError, decode_mask, fit_display_mask, parse_keypoints_upload

#: JSON number tokens Python's reader takes; the first three are not finite numbers at all.
NOT_FINITE = ("NaN", "Infinity", "-Infinity")
HUGE = ("1e308", "-1e308")


@pytest.fixture(scope="module")
def policy():
    import puba_agents
    from puba_env import ENV_IDS
    return puba_agents.pretrained(ENV_IDS["reach"], method="distilled")  # the studio's own


class Tab:
    """One WebSocket client: reads frames (acknowledging them, as the page does) and remembers
    every text message the server sent."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws = ws
        self.texts: list[dict] = []
        self.states: list[dict] = []
        self.marker = 0

    async def frame(self) -> dict:
        while True:
            msg = await self.ws.receive(timeout=20)
            if msg.type == aiohttp.WSMsgType.TEXT:
                self.texts.append(json.loads(msg.data))
                continue
            assert msg.type == aiohttp.WSMsgType.BINARY, msg
            n = struct.unpack("<I", msg.data[:4])[0]
            state = json.loads(msg.data[4:4 + n])
            await self.ws.send_str('{"type": "ack"}')
            self.states.append(state)
            return state

    async def until(self, ok, frames: int = 50) -> dict:
        """The first state within ``frames`` frames for which ``ok(state)``, else the last."""
        for _ in range(frames):
            state = await self.frame()
            if ok(state):
                break
        return state

    async def send(self, *texts: str) -> dict:
        """Send raw messages, then the state once the server has applied them: commands run in
        order, so a left-wrist target sent last, once seen, says the ones before ran too."""
        self.marker += 1
        mark = [400.0 + self.marker, 60.0]
        for text in texts:
            await self.ws.send_str(text)
        await self.ws.send_str(json.dumps({"type": "target", "wrist": "l", "x": mark[0], "y": mark[1]}))
        while True:
            state = await self.frame()
            if state["targets"][1] == mark:
                return state


async def _every_field(url: str) -> Tab:
    async with aiohttp.ClientSession() as http, http.ws_connect(url + "ws") as ws:
        tab = Tab(ws)
        await tab.frame()
        s = await tab.send()
        w, h = s["width"], s["height"]
        edge = {"1e308": (w - 1, h - 1), "-1e308": (0, 0)}

        # target: x and y clipped into the photo when huge, ignored when not finite; wrist must
        # be "r" or "l".
        for axis, other in (("x", '"y": 200'), ("y", '"x": 200')):
            s = await tab.send('{"type": "target", "wrist": "r", "x": 250, "y": 250}')
            for tok in NOT_FINITE:
                s = await tab.send(f'{{"type": "target", "wrist": "r", "{axis}": {tok}, {other}}}')
                assert s["targets"][0] == [250, 250], (axis, tok)
            for tok in HUGE:
                s = await tab.send(f'{{"type": "target", "wrist": "r", "{axis}": {tok}, {other}}}')
                want = [edge[tok][0], 200] if axis == "x" else [200, edge[tok][1]]
                assert s["targets"][0] == want, (axis, tok)
        before = s["targets"][0]
        for tok in NOT_FINITE + HUGE:
            s = await tab.send(f'{{"type": "target", "wrist": {tok}, "x": 30, "y": 30}}')
            assert s["targets"][0] == before, tok

        # push_start: a push only from a finite point (clipped into the photo).
        for axis, other in (("x", '"y": 250'), ("y", '"x": 250')):
            for tok in NOT_FINITE:
                s = await tab.send(f'{{"type": "push_start", "{axis}": {tok}, {other}}}')
                assert s["push"] is None, (axis, tok)
            for tok in HUGE:
                s = await tab.send(f'{{"type": "push_start", "{axis}": {tok}, {other}}}')
                assert s["push"] is not None, (axis, tok)
                s = await tab.send(f'{{"type": "push_end", "x": {tok}}}')  # (fields it has not)
                assert s["push"] is None

        # push_move: the drag vector from the clipped pointer, or unchanged.
        origin = np.round(s["keypoints"]["thorax"])
        for axis in (0, 1):
            s = await tab.send(json.dumps({"type": "push_start", "x": origin[0], "y": origin[1]}))
            name = ("x", "y")[axis]
            kept = f'"{("y", "x")[axis]}": {origin[1 - axis]}'
            for tok in NOT_FINITE:
                s = await tab.send(f'{{"type": "push_move", "{name}": {tok}, {kept}}}')
                assert s["push"]["vector"] == [0, 0], (name, tok)
            for tok in HUGE:
                s = await tab.send(f'{{"type": "push_move", "{name}": {tok}, {kept}}}')
                want = [0.0, 0.0]
                want[axis] = edge[tok][axis] - origin[axis]
                assert s["push"]["vector"] == want, (name, tok)
            for _ in range(15):  # the body under the largest push a drag can give
                s = await tab.frame()
            await tab.send('{"type": "push_end"}')

        # on/off switches take true or false only; an unknown type is nothing.
        for kind in ("side_by_side", "record"):
            for tok in NOT_FINITE + HUGE:
                s = await tab.send(f'{{"type": "{kind}", "on": {tok}}}')
                assert s["side_by_side"] is False and s["recording"] is False, (kind, tok)
        for tok in NOT_FINITE + HUGE + ('"sideways"',):
            s = await tab.send(f'{{"type": {tok}}}', f'{{"type": "let_go", "mode": {tok}}}')
            assert s["let_go_mode"] == "arms", tok
        # (a target ends a let-go, so these two are not followed by one)
        await ws.send_str('{"type": "let_go", "mode": "all", "x": NaN}')  # a field it has not
        s = await tab.until(lambda s: s["mode"] == "passive")
        assert s["mode"] == "passive" and s["let_go_mode"] == "all"
        await ws.send_str('{"type": "reset", "y": NaN}')
        assert (await tab.until(lambda s: s["mode"] == "reach"))["mode"] == "reach"
        return tab


def test_every_websocket_field_huge_nan_or_infinite_is_clipped_or_ignored(policy, caplog):
    caplog.set_level(logging.WARNING, logger="puba.studio")
    with running_studio(policy=policy) as (url, studio):
        tab = asyncio.run(_every_field(url))
    records = [r for r in caplog.records if r.name == "puba.studio"]
    assert not [r.getMessage() for r in records if r.levelno >= logging.ERROR]
    assert not [t for t in tab.texts if t.get("type") == "error"], tab.texts
    for state in tab.states:  # and the person stayed a person
        for panel in state["panels"].values():
            assert all(math.isfinite(v) for xy in panel.values() for v in xy), state["step"]
    ignored = sum("ignored a malformed message" in r.getMessage() for r in records)
    # (x and y of target, push_start and push_move with 3 values that are not numbers; wrist,
    # side_by_side and record with 5 values; type and let_go's mode with 6)
    assert ignored >= 6 * len(NOT_FINITE) + 3 * len(NOT_FINITE + HUGE) + 2 * (len(NOT_FINITE + HUGE) + 1)


def test_command_numbers_too_large_for_a_float_are_refused():
    for value in (10 ** 400, -(10 ** 400), float("nan"), float("inf"), "1", None, [1], True):
        with pytest.raises(ValueError, match="finite numbers"):
            studio_server.check_command({"type": "push_move", "x": value, "y": 1})
    for kind in (["target"], {"a": 1}, 1e308, None):
        with pytest.raises(ValueError, match="unknown command"):
            studio_server.check_command({"type": kind})
    assert studio_server.check_command({"type": "push_move", "x": 1e308, "y": -3})["point"] == [1e308, -3.0]


# -- the upload's messages -------------------------------------------------------------------
def puba13(kp) -> bytes:
    return json.dumps({"format": "puba-13", "keypoints": np.asarray(kp).tolist()}).encode()


def test_keypoint_upload_messages_are_clear():
    from puba_render.demo_person import demo_person
    _, kp = demo_person(300)
    with pytest.raises(UploadError) as err:
        parse_keypoints_upload(b'{"hello": 1}', (300, 300))
    assert str(err.value).startswith("keypoints file: no keypoints found")
    assert str(err.value).count("keypoints file") == 1
    for value in (float("nan"), float("inf"), -float("inf")):
        bad = kp.copy()
        bad[K["thorax"], 1] = value
        with pytest.raises(UploadError, match=r"^keypoints file: keypoints with NaN or infinite values: thorax"):
            parse_keypoints_upload(puba13(bad), (300, 300))
    coco = [[0.0, 0.0, 0.0] for _ in range(17)]
    for i in (5, 6, 7, 8, 9, 10, 11, 12):
        coco[i] = [100.0 + i, 100.0 + 5 * i, 0.9]
    coco[6][0] = float("nan")
    with pytest.raises(UploadError, match="NaN or infinite values: right_shoulder$"):
        parse_keypoints_upload(json.dumps(coco).encode(), (300, 300))


# -- the person mask ------------------------------------------------------------------------
def _png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def test_a_mask_is_any_8_bit_image_of_the_photos_size():
    person = np.zeros((60, 80), bool)
    person[10:50, 20:45] = True
    grey = np.where(person, 255, 0).astype(np.uint8)
    colour = np.zeros((60, 80, 3), np.uint8)
    colour[person] = (40, 250, 250)  # a light yellow (BGR) person: grey level 224
    colour[~person] = (200, 30, 30)  # on a dark blue: grey level 44
    jpeg = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, 70])[1].tobytes()
    cut_out = np.zeros((60, 80, 4), np.uint8)  # white everywhere, opaque only on the person
    cut_out[..., :3] = 255
    cut_out[person, 3] = 255
    for data in (_png(grey), _png(colour), jpeg, _png(cut_out)):
        got = decode_mask(data, (80, 60))
        assert got.dtype == bool and got.shape == (60, 80)
        assert np.mean(got == person) > 0.99
    with pytest.raises(UploadError, match=r"^mask: 60x80 px, but the photo is 80x60; the mask must have the photo's size"):
        decode_mask(_png(grey.T.copy()), (80, 60))
    with pytest.raises(UploadError, match="16-bit"):
        decode_mask(_png(grey.astype(np.uint16) * 257), (80, 60))
    with pytest.raises(UploadError, match="no pixel is brighter than 127"):
        decode_mask(_png(np.full((60, 80), 127, np.uint8)), (80, 60))
    with pytest.raises(UploadError, match="not an image"):
        decode_mask(b"white is the person", (80, 60))
    with pytest.raises(UploadError, match="broken"):
        decode_mask(_png(grey)[:60], (80, 60))
    scaled = fit_display_mask(person, (120, 160))
    assert scaled.shape == (120, 160) and abs(scaled.mean() - person.mean()) < 0.01


async def _upload(url: str, photo: bytes, keypoints: bytes, mask: bytes) -> tuple[int, dict]:
    async with aiohttp.ClientSession() as http, http.ws_connect(url + "ws") as ws:
        async with http.get(url) as page:  # the page's upload form has the field
            assert re.search(r'<input type="file" id="mask" name="mask"', await page.text())
        hello = await ws.receive_json(timeout=20)
        form = aiohttp.FormData()
        form.add_field("photo", photo, filename="person.png", content_type="image/png")
        form.add_field("keypoints", keypoints, filename="person.json", content_type="application/json")
        form.add_field("mask", mask, filename="mask.png", content_type="image/png")
        async with http.post(f"{url}upload?tab={hello['tab']}", data=form) as resp:
            return resp.status, await resp.json()


def test_the_upload_takes_a_mask_of_the_photos_size(policy, monkeypatch):
    """The mask reaches the studio's renderer at the displayed photo's size."""
    from puba_render.demo_person import demo_person
    photo, kp = demo_person(300)
    photo_png = _png(cv2.cvtColor(photo, cv2.COLOR_RGB2BGR))
    # All of the photo but a disc over the left hand, which segmentation would find
    person = np.full((300, 300), 255, np.uint8)
    cv2.circle(person, tuple(int(v) for v in kp[K["l_wrist"]]), 14, 0, -1)
    seen = []

    class Session(studio_server.StudioSession):
        def __init__(self, *args, mask=None, **kw):
            super().__init__(*args, mask=mask, **kw)
            seen.append((mask, self))

    monkeypatch.setattr(studio_server, "StudioSession", Session)
    with running_studio(policy=policy) as (url, studio):
        status, body = asyncio.run(_upload(url, photo_png, puba13(kp), _png(person[:, :200])))
        assert status == 400 and body["error"] == (
            "mask mask.png: 200x300 px, but the photo is 300x300; the mask must have the photo's size")
        bad = kp.copy()
        bad[K["l_wrist"]] = np.nan
        status, body = asyncio.run(_upload(url, photo_png, puba13(bad), _png(person)))
        assert status == 400 and "NaN or infinite values: l_wrist" in body["error"]
        status, body = asyncio.run(_upload(url, photo_png, puba13(kp), _png(person)))
        assert status == 200 and body["mask"] is True, body
    masked = [(m, session) for m, session in seen if m is not None]
    assert len(masked) == 1
    mask, session = masked[0]
    assert mask.shape == (512, 512) and mask.dtype == bool
    assert abs(mask.mean() - (person > 127).mean()) < 0.001
    # The renderer cut the person along it: the hand, a part of the person in the tab's first
    # session (the same picture at 512 px, segmented without a mask), is not in the upload's.
    first = next(session for m, session in seen if m is None)
    assert first.renderer.segmentation.person[~mask].sum() > 100
    assert not session.renderer.segmentation.person[~mask].any()
    assert session.renderer.segmentation.person.sum() > 0.8 * first.renderer.segmentation.person.sum()
