"""`puba-studio`: a local web page where a person in a photo is dragged and pushed, live.

An aiohttp server. Every browser tab opens one WebSocket and gets its own `StudioSession`;
a task per tab steps it at 50 steps a second in a worker thread and streams frames back as
JPEG, at most two ahead of what the page has drawn, so a slow tab gets fewer frames, never a
queue of stale ones. Messages from the page are small JSON commands;
anything malformed (NaN, infinite or non-numeric coordinates among them) is logged and ignored,
and points are clipped into the photo. Drawn paths, chained targets, the timeline (play,
pause, restart, seek), the world and the speed are commands too; a take's files (its --track
file, its keypoints, the photo) are served from the tab's session by the tab's id
(`take_export`). A still frame (paused or scrubbed) is sent as PNG, exactly as rendered.
Uploads are decoded in memory
(`puba_render.studio.uploads`); recordings are written to the server's own temporary folder
and served by an id the server made, so no client-supplied path reaches the file system.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import secrets
import shutil
import struct
import sys
import tempfile
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from aiohttp import WSMsgType, web

from puba_render.studio.session import FPS, LET_GO_MODES, WORLDS, StudioSession, demo_photo
from puba_render.take import MAX_PATH_POINTS
from puba_render.studio.uploads import (MAX_UPLOAD_BYTES, UploadError, decode_mask, decode_photo,
                                        fit_display, fit_display_mask, parse_keypoints_upload)

log = logging.getLogger("puba.studio")

IDLE_SECONDS = 600.0  # a tab with no input for 10 minutes is freed
MAX_CATCH_UP = 5  # steps simulated at once when the loop fell behind; further behind, time slips
JPEG_QUALITY = 85
#: Frames sent ahead of the page's drawing: two hide the round trip of the acknowledgement
#: (one alone caps a tab near 35 frames/s), more would only queue stale frames.
MAX_IN_FLIGHT = 2
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
JANITOR: web.AppKey[asyncio.Task] = web.AppKey("janitor", asyncio.Task)
COMMANDS = {"target", "push_start", "push_move", "push_end", "let_go", "reset", "side_by_side",
            "record", "ack", "path", "chain", "play", "pause", "restart", "seek", "world", "speed"}
#: The largest WebSocket message: a drawn path of `MAX_PATH_POINTS` [x, y, t] points fits.
MAX_MESSAGE_BYTES = 512 * 1024
#: What a take's export gives, by the name in its URL (`Studio.take_export`).
EXPORTS = {"track.json": "application/json", "keypoints.json": "application/json",
           "photo.png": "image/png"}


def static_file(name: str) -> bytes:
    return (resources.files("puba_render.studio") / "static" / name).read_bytes()


@dataclass
class Person:
    """What a new tab starts on: a photo (long side 512 px) and its keypoints."""

    photo: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray | None = None


@dataclass
class Tab:
    """One browser tab: its session, its socket and what the stepping loop needs."""

    id: str
    session: StudioSession
    ws: web.WebSocketResponse
    commands: deque = field(default_factory=deque)
    in_flight: int = 0  # frames sent that the page has not drawn yet
    sent_at: float = 0.0
    last_input: float = field(default_factory=time.monotonic)
    frames_sent: int = 0
    recordings: dict[str, Path] = field(default_factory=dict)
    push_origin: np.ndarray | None = None  # where the held push was grabbed, photo px
    finished: tuple | None = None  # (session, poses) of a stopped recording to write
    closed: bool = False
    take_sent: tuple | None = None  # (id, revision) of the take whose paths the page has
    changed: bool = True  # whether the page's frame is out of date (a command, a step)
    wake: asyncio.Event = field(default_factory=asyncio.Event)  # set by each command


def _finite(value: Any) -> float | None:
    """``value`` as a float when it is a finite JSON number (not a bool), else None. Python's
    JSON reader turns NaN, Infinity and 1e309 into floats and long digit strings into ints
    too large for a float: all of them are refused here."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        v = float(value)
    except OverflowError:
        return None
    return v if math.isfinite(v) else None


def check_command(msg: Any) -> dict[str, Any]:
    """A page command, validated; ValueError naming what is wrong. Points are finite but not
    yet bounded: `Studio._apply` clips them to the photo of the session they reach."""
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str) or msg["type"] not in COMMANDS:
        raise ValueError(f"unknown command {str(msg)[:80]!r}")
    kind = msg["type"]

    def point(*names: str) -> list[float]:
        vals = [_finite(msg.get(n)) for n in names]
        if any(v is None for v in vals):
            raise ValueError(f"{kind}: {', '.join(names)} must be finite numbers")
        return vals

    if kind == "target":
        if msg.get("wrist") not in ("r", "l"):
            raise ValueError("target: wrist must be 'r' or 'l'")
        return {"type": kind, "wrist": msg["wrist"], "point": point("x", "y")}
    if kind in ("push_start", "push_move"):
        return {"type": kind, "point": point("x", "y")}
    if kind == "let_go":
        mode = msg.get("mode")  # none: the session's own
        if mode is None:
            return {"type": kind}
        if not isinstance(mode, str) or mode not in LET_GO_MODES:
            raise ValueError(f"let_go: mode must be one of {', '.join(LET_GO_MODES)}")
        return {"type": kind, "mode": mode}
    if kind in ("side_by_side", "record"):
        if not isinstance(msg.get("on"), bool):
            raise ValueError(f"{kind}: 'on' must be true or false")
        return {"type": kind, "on": msg["on"]}
    if kind == "chain":
        if msg.get("wrist") not in ("r", "l"):
            raise ValueError("chain: wrist must be 'r' or 'l'")
        return {"type": kind, "wrist": msg["wrist"], "point": point("x", "y")}
    if kind == "path":
        if msg.get("wrist") not in ("r", "l"):
            raise ValueError("path: wrist must be 'r' or 'l'")
        pts = msg.get("points")
        if not isinstance(pts, list) or not 1 <= len(pts) <= MAX_PATH_POINTS:
            raise ValueError(f"path: 'points' must be a list of 1 to {MAX_PATH_POINTS} [x, y, t] points")
        out = []
        for q in pts:
            vals = [_finite(v) for v in q] if isinstance(q, list) and len(q) == 3 else [None]
            if any(v is None for v in vals):
                raise ValueError("path: each point is [x, y, t], finite numbers")
            out.append(vals)
        return {"type": kind, "wrist": msg["wrist"], "points": out}
    if kind == "seek":
        f = _finite(msg.get("frame"))
        if f is None:
            raise ValueError("seek: 'frame' must be a finite number")
        return {"type": kind, "frame": int(max(-1e9, min(1e9, f)))}
    if kind == "world":
        if msg.get("world") not in WORLDS:
            raise ValueError(f"world: must be one of {', '.join(WORLDS)}")
        return {"type": kind, "world": msg["world"]}
    if kind == "speed":
        v = _finite(msg.get("speed"))
        if v is None or not 0.25 <= v <= 4.0:
            raise ValueError("speed: a number between 0.25 and 4")
        return {"type": kind, "speed": v}
    return {"type": kind}


class Studio:
    """The server's state: the shared policy, the default person, the tabs and a temp folder."""

    def __init__(self, person: Person, *, policy: Any = None, idle_seconds: float = IDLE_SECONDS,
                 workers: int = 4) -> None:
        if policy is None:
            import puba_agents
            from puba_env import ENV_IDS
            policy = puba_agents.pretrained(ENV_IDS["reach"], method="distilled")
        if not isinstance(policy, dict):
            # Drawn paths are the Track policy's: the one puba-animate uses, so that a take's
            # file replays to the same frames.
            from puba_render.animator import ANIMATION_POLICY, load_policy
            policy = {"reach": policy, "track": load_policy("track", ANIMATION_POLICY)}
        self.policy = policy
        self.person = person
        self.idle_seconds = float(idle_seconds)
        self.tabs: dict[str, Tab] = {}
        self.tmp = Path(tempfile.mkdtemp(prefix="puba-studio-"))
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="puba-studio")
        self._writing: set[asyncio.Task] = set()

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        shutil.rmtree(self.tmp, ignore_errors=True)

    async def run_blocking(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self.pool, fn, *args)

    # -- the app -------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(client_max_size=MAX_UPLOAD_BYTES + 256 * 1024)
        app.router.add_get("/", self.index)
        app.router.add_get("/studio.js", self.script)
        app.router.add_get("/favicon.ico", self.no_icon)
        app.router.add_get("/ws", self.websocket)
        app.router.add_post("/upload", self.upload)
        app.router.add_get("/recording/{tab}/{rec}", self.recording)
        app.router.add_get("/take/{tab}/{what}", self.take_export)
        app.on_startup.append(self._start_janitor)
        app.on_cleanup.append(self._cleanup)
        return app

    async def index(self, request: web.Request) -> web.Response:
        return web.Response(body=static_file("index.html"), content_type="text/html")

    async def no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def script(self, request: web.Request) -> web.Response:
        return web.Response(body=static_file("studio.js"), content_type="application/javascript")

    async def _start_janitor(self, app: web.Application) -> None:
        app[JANITOR] = asyncio.create_task(self._janitor())

    async def _cleanup(self, app: web.Application) -> None:
        app[JANITOR].cancel()
        for tab in list(self.tabs.values()):
            await tab.ws.close()
        self.close()

    async def _janitor(self) -> None:
        while True:
            await asyncio.sleep(min(30.0, max(0.2, self.idle_seconds / 4)))
            now = time.monotonic()
            for tab in list(self.tabs.values()):
                if now - tab.last_input > self.idle_seconds:
                    log.info("tab %s idle for %.0f s: freed", tab.id[:6], now - tab.last_input)
                    await self._send_json(tab, {"type": "expired",
                                                "message": "This session was idle and has been freed: reload the page."})
                    await tab.ws.close()

    # -- one tab -------------------------------------------------------------------------
    async def _send_json(self, tab: Tab, msg: dict[str, Any]) -> None:
        if not tab.ws.closed:
            try:
                await tab.ws.send_str(json.dumps(msg))
            except (ConnectionError, RuntimeError):
                pass

    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES, heartbeat=30.0)
        await ws.prepare(request)
        p = self.person
        session = await self.run_blocking(lambda: StudioSession(p.photo, p.keypoints, self.policy, p.confidence))
        tab = Tab(secrets.token_urlsafe(16), session, ws)
        tab.commands.append({"type": "warm"})  # the Track env made before the first path ends
        self.tabs[tab.id] = tab
        log.info("tab %s opened (%d open)", tab.id[:6], len(self.tabs))
        await self._send_json(tab, {"type": "hello", "tab": tab.id, "fps": FPS,
                                    "detector": await self.run_blocking(_detector)})
        loop_task = asyncio.create_task(self._step_loop(tab))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._on_text(tab, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    log.warning("tab %s: ignored a binary WebSocket message (%d bytes)", tab.id[:6], len(msg.data))
                elif msg.type == WSMsgType.ERROR:
                    log.warning("tab %s: WebSocket error %s", tab.id[:6], ws.exception())
        finally:
            tab.closed = True
            loop_task.cancel()
            try:
                await loop_task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - the tab is gone either way
                pass
            self.tabs.pop(tab.id, None)
            tab.session.close()  # (an upload may have replaced the first one)
            for path in tab.recordings.values():
                path.unlink(missing_ok=True)
            log.info("tab %s closed (%d open)", tab.id[:6], len(self.tabs))
        return ws

    def _on_text(self, tab: Tab, data: str) -> None:
        try:
            cmd = check_command(json.loads(data))
        except (ValueError, TypeError, RecursionError) as exc:
            log.warning("tab %s: ignored a malformed message: %s", tab.id[:6], str(exc)[:200])
            return
        if cmd["type"] == "ack":
            tab.in_flight = max(0, tab.in_flight - 1)
            return
        tab.last_input = time.monotonic()
        tab.commands.append(cmd)
        tab.wake.set()

    @staticmethod
    def _apply(tab: Tab, cmd: dict[str, Any]) -> None:
        """One command, in the worker thread, between steps (so the session is never changed
        while it steps)."""
        kind, session = cmd["type"], tab.session
        if "point" in cmd:
            # Onto the photo, as the page clamps its pointer: a drag vector made of points
            # far off (1e308) would overflow into an infinite push force.
            cmd = {**cmd, "point": _on_photo(session, cmd["point"])}
        if kind == "target":
            session.set_target(cmd["wrist"], cmd["point"])
        elif kind == "push_start":
            session.start_push(cmd["point"])
            tab.push_origin = cmd["point"]
        elif kind == "push_move":
            if tab.push_origin is not None:
                session.drag_push(cmd["point"] - tab.push_origin)
        elif kind == "push_end":
            session.end_push()
            tab.push_origin = None
        elif kind == "replace":  # an uploaded person
            tab.session = cmd["session"]
            tab.push_origin = None
            session.close()
        elif kind == "let_go":
            session.let_go(cmd.get("mode"))
        elif kind == "reset":
            session.reset()
        elif kind == "side_by_side":
            session.set_side_by_side(cmd["on"])
        elif kind == "record":
            if cmd["on"]:
                session.start_recording()
            else:
                tab.finished = (session, session.stop_recording())
        elif kind == "path":
            session.draw_path(cmd["wrist"], cmd["points"])
        elif kind == "chain":
            session.chain_target(cmd["wrist"], cmd["point"])
        elif kind == "play":
            session.play()
        elif kind == "pause":
            session.pause()
        elif kind == "restart":
            session.restart()
        elif kind == "seek":
            session.seek(cmd["frame"])
        elif kind == "world":
            session.set_world(cmd["world"])
        elif kind == "speed":
            session.set_speed(cmd["speed"])
        elif kind == "warm":
            session.warm()
        elif kind == "export":  # from take_export, answered through its future
            try:
                result = _export(session, cmd["what"])
            except Exception as exc:  # noqa: BLE001 - handed to the request
                cmd["loop"].call_soon_threadsafe(_settle, cmd["future"], None, exc)
            else:
                cmd["loop"].call_soon_threadsafe(_settle, cmd["future"], result, None)

    def _work(self, tab: Tab, steps: int, render: bool) -> tuple[bytes | None, dict | None]:
        """In a worker thread: apply the page's commands, step, and maybe encode a frame (only
        when it changed: a paused timeline sends nothing new). The frame, and the take's
        paths when a new take began."""
        while tab.commands:
            cmd = tab.commands.popleft()
            tab.changed = True
            try:
                self._apply(tab, cmd)
            except ValueError as exc:
                log.warning("tab %s: ignored command %s: %s", tab.id[:6], cmd["type"], exc)
        s = tab.session
        if s.take is not None and (tab.take_sent is None or s.take.version != tab.take_sent[0]):
            steps = 0  # a take just began: its frame 0 goes out first, with no step taken
        for _ in range(steps):
            tab.changed = s.step() or tab.changed
        if not render or not tab.changed:
            return None, None
        tab.changed = False
        img = cv2.cvtColor(s.render(), cv2.COLOR_RGB2BGR)
        state = s.state()
        if state["timeline"]["playing"]:
            ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            state["image"] = "jpeg"
        else:  # a still (paused, scrubbed) frame is sent exactly as rendered
            ok, data = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            state["image"] = "png"
        state["frame"] = tab.frames_sent
        state["server_time"] = time.time()
        take = None
        tid = None if s.take is None else (s.take.version, s.take.revision)
        if tid != tab.take_sent:
            take = {"type": "take", "take": None if s.take is None else s.take.summary(full=True)}
            tab.take_sent = tid
        head = json.dumps(state).encode()
        return struct.pack("<I", len(head)) + head + data.tobytes(), take

    async def _step_loop(self, tab: Tab) -> None:
        """Steps at 50 a second against the clock; a frame whenever the page is ready."""
        dt = 1.0 / FPS
        t0 = time.monotonic()
        done = 0
        while not tab.closed:
            now = time.monotonic()
            due = int((now - t0) / dt) - done
            if due > MAX_CATCH_UP:  # far behind (a busy machine): let time slip, not the state
                t0 += (due - MAX_CATCH_UP) * dt
                due = MAX_CATCH_UP
            if tab.in_flight and now - tab.sent_at > 2.0:
                tab.in_flight = 0  # a lost acknowledgement must not freeze the page
            render = tab.in_flight < MAX_IN_FLIGHT and due > 0
            if due > 0 or tab.commands:
                try:
                    frame, take = await self.run_blocking(self._work, tab, max(0, due), render)
                except Exception:  # noqa: BLE001 - report, keep serving the other tabs
                    log.exception("tab %s: the animation failed; restarting it", tab.id[:6])
                    await self._send_json(tab, {"type": "error", "message": "the animation failed and was reset"})
                    await self.run_blocking(tab.session.reset)
                    frame, take = None, None
                if take is not None:
                    await self._send_json(tab, take)
                done += max(0, due)
                if tab.finished is not None:
                    (session, rec), tab.finished = tab.finished, None
                    task = asyncio.create_task(self._finish_recording(tab, session, rec))
                    self._writing.add(task)  # held until done: the loop keeps only weak references
                    task.add_done_callback(self._writing.discard)
                if frame is not None and not tab.ws.closed:
                    tab.in_flight += 1
                    tab.sent_at = time.monotonic()
                    tab.frames_sent += 1
                    try:
                        await tab.ws.send_bytes(frame)
                    except (ConnectionError, RuntimeError):
                        return
            wait = t0 + (done + 1) * dt - time.monotonic()
            if wait > 0:
                # A command wakes the loop at once: a drawn path plays without waiting for
                # the next tick.
                tab.wake.clear()
                try:
                    await asyncio.wait_for(tab.wake.wait(), wait)
                except asyncio.TimeoutError:
                    pass

    async def _finish_recording(self, tab: Tab, session: StudioSession, rec: list) -> None:
        """Write a stopped recording as an MP4 (H.264, 50 fps) into the server's temp folder."""
        from puba_render.video import write_video
        if not rec:
            await self._send_json(tab, {"type": "error", "message": "nothing recorded yet: press record, move, then stop"})
            return
        await self._send_json(tab, {"type": "recording_busy", "steps": len(rec)})
        rec_id = secrets.token_urlsafe(8)
        path = self.tmp / f"{tab.id}-{rec_id}.mp4"
        try:
            out = await self.run_blocking(
                lambda: write_video((session.render_recorded(poses) for poses in rec), path, fps=FPS))
        except Exception as exc:  # noqa: BLE001 - shown in the page
            log.exception("tab %s: writing the recording failed", tab.id[:6])
            await self._send_json(tab, {"type": "error", "message": f"writing the video failed: {exc}"})
            return
        tab.recordings[rec_id] = out
        await self._send_json(tab, {"type": "recording", "url": f"/recording/{tab.id}/{rec_id}",
                                    "steps": len(rec), "seconds": len(rec) / FPS,
                                    "filename": f"puba-studio-{time.strftime('%Y%m%d-%H%M%S')}{out.suffix}"})

    async def recording(self, request: web.Request) -> web.StreamResponse:
        tab = self.tabs.get(request.match_info["tab"])
        path = None if tab is None else tab.recordings.get(request.match_info["rec"])
        if path is None or not path.is_file():
            raise web.HTTPNotFound(text="no such recording (recordings last as long as their tab)")
        return web.FileResponse(path, headers={
            "Content-Type": "video/mp4" if path.suffix == ".mp4" else "application/octet-stream",
            "Content-Disposition": f'attachment; filename="puba-studio{path.suffix}"'})

    async def take_export(self, request: web.Request) -> web.Response:
        """A tab's take as a file: track.json (the --track file `puba-animate PHOTO --track`
        replays), keypoints.json (what --save-keypoints writes) or photo.png (the photo it was
        made on). Made in the tab's worker between steps."""
        tab = self.tabs.get(request.match_info["tab"])
        what = request.match_info["what"]
        if tab is None or what not in EXPORTS:
            raise web.HTTPNotFound(text="no such tab or export (takes last as long as their tab)")
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        tab.commands.append({"type": "export", "what": what, "future": future, "loop": loop})
        tab.wake.set()
        try:
            body = await asyncio.wait_for(future, 60)
        except ValueError as exc:
            raise web.HTTPConflict(text=str(exc)) from None
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return web.Response(body=body, headers={
            "Content-Type": EXPORTS[what],
            "Content-Disposition": f'attachment; filename="puba-take-{stamp}-{what}"'})

    # -- uploads -------------------------------------------------------------------------
    async def upload(self, request: web.Request) -> web.Response:
        def refuse(message: str, status: int = 400) -> web.Response:
            log.warning("upload refused: %s", message)
            return web.json_response({"error": message}, status=status)

        tab = self.tabs.get(request.query.get("tab", ""))
        if tab is None:
            return refuse("unknown or expired session: reload the page", 404)
        try:
            fields = await _read_form(request)
        except UploadError as exc:
            return refuse(str(exc), 413 if "larger" in str(exc) else 400)
        photo_bytes = fields.get("photo")
        if not photo_bytes:
            return refuse("choose a photo to upload")
        try:
            photo = decode_photo(photo_bytes, f"photo {fields.get('photo_name', '')}".strip())
            size = (photo.shape[1], photo.shape[0])
            mask = None  # an optional person mask the user made, white = person
            if fields.get("mask"):
                mask = decode_mask(fields["mask"], size, f"mask {fields.get('mask_name', '')}".strip())
            if fields.get("keypoints"):
                kp, conf = parse_keypoints_upload(fields["keypoints"], size)
            elif fields.get("detect") == b"1":
                kp, conf = await self.run_blocking(_detect, photo)
            else:
                raise UploadError("a photo needs its keypoints file (JSON)"
                                  + ("" if _detector() else "; the pose detector is not installed"))
            photo, kp = fit_display(photo, kp)
            if mask is not None:
                mask = fit_display_mask(mask, photo.shape[:2])
            session = await self.run_blocking(
                lambda: StudioSession(photo, kp, self.policy, conf, mask=mask))
        except UploadError as exc:
            return refuse(str(exc))
        except (ValueError, RuntimeError) as exc:  # a pose the body fit cannot use
            return refuse(f"cannot animate this person: {exc}")
        tab.commands.append({"type": "replace", "session": session})
        tab.last_input = time.monotonic()
        return web.json_response({"ok": True, "width": photo.shape[1], "height": photo.shape[0],
                                  "mask": mask is not None})


async def _read_form(request: web.Request) -> dict[str, Any]:
    """The multipart fields, read into memory with the size limit enforced while reading."""
    if not request.content_type.startswith("multipart/"):
        raise UploadError("send the upload as a multipart form")
    reader = await request.multipart()
    out: dict[str, Any] = {}
    total = 0
    while True:
        part = await reader.next()
        if part is None:
            return out
        name = part.name
        if name not in ("photo", "keypoints", "detect", "mask"):
            await part.release()
            continue
        chunks = []
        while True:
            chunk = await part.read_chunk(256 * 1024)
            if not chunk:
                break
            total += len(chunk)
            if total > MAX_UPLOAD_BYTES:
                raise UploadError(f"the upload is larger than {MAX_UPLOAD_BYTES // (1024 * 1024)} MB")
            chunks.append(chunk)
        out[name] = b"".join(chunks)
        if name in ("photo", "mask") and part.filename:
            out[f"{name}_name"] = Path(part.filename).name[:80]


def _settle(future: asyncio.Future, result: Any, exc: BaseException | None) -> None:
    if not future.done():
        if exc is not None:
            future.set_exception(exc)
        else:
            future.set_result(result)


def _export(session: StudioSession, what: str) -> bytes:
    """The bytes of one of a session's `EXPORTS`."""
    if what == "track.json":
        return (json.dumps(session.take_file().to_json()) + "\n").encode()
    if what == "keypoints.json":
        from puba_render.cli import trajectory_json
        data = trajectory_json(session.fit.photo_keypoints, session.take_keypoints(),
                               (session.width, session.height))
        return (json.dumps(data) + "\n").encode()
    ok, png = cv2.imencode(".png", cv2.cvtColor(session.photo, cv2.COLOR_RGB2BGR))
    return png.tobytes()


def _on_photo(session: StudioSession, point: list[float]) -> np.ndarray:
    """A finite photo-pixel point clipped into the session's photo."""
    return np.clip(np.asarray(point, np.float64), 0.0, [session.width - 1.0, session.height - 1.0])


def _detector() -> bool:
    from puba_render.detect import detector_available
    return detector_available()


def _detect(photo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from puba_render.detect import DetectorUnavailableError, NoPersonDetectedError, detect_pose
    try:
        return detect_pose(photo)
    except DetectorUnavailableError:
        raise UploadError("the pose detector is not installed: upload a keypoints file "
                          "(or run `python -m puba_render.install_detector`)") from None
    except NoPersonDetectedError as exc:
        raise UploadError(f"no person found in the photo: {exc}") from None


# -- the command ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-studio", allow_abbrev=False, description=(
        "Open a photo in the browser and drag the person's hands or push them, live. Without "
        "a PHOTO the built-in illustrated person is shown."))
    p.add_argument("photo", nargs="?", type=Path, help="photo of a person (PNG, JPEG, ...)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--keypoints", type=Path, help="the photo's keypoints (any layout puba-animate reads)")
    g.add_argument("--detect", action="store_true", help="detect the keypoints (needs the detect extra)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8050, help="port (default 8050; 0 picks a free one)")
    p.add_argument("--idle-minutes", type=float, default=IDLE_SECONDS / 60,
                   help="free a tab's session after this long without input (default 10)")
    return p


def load_person(args: argparse.Namespace) -> Person:
    """The person every new tab starts on, from the command line (the photo scaled to 512 px)."""
    from puba_render import cli
    if args.photo is None:
        if args.keypoints is not None or args.detect:
            raise cli.InputError("--keypoints and --detect need a PHOTO")
        photo, kp = demo_photo(512)
        return Person(photo, kp)
    ns = argparse.Namespace(photo=args.photo, demo=False, keypoints=args.keypoints,
                            detect=args.detect, person=0)
    photo, kp, conf = cli.load_person(ns)
    photo, kp = fit_display(photo, kp)
    return Person(photo, kp, conf)


async def serve(studio: Studio, host: str, port: int) -> tuple[web.AppRunner, str]:
    """Start serving; the runner (to clean up) and the page's URL."""
    runner = web.AppRunner(studio.app(), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    sock = site._server.sockets[0]  # the real port when port is 0
    actual = sock.getsockname()[1]
    if host in ("0.0.0.0", "::", ""):  # every address: this machine's own is one of them
        host = "127.0.0.1"
    shown = f"[{host}]" if ":" in host else host
    return runner, f"http://{shown}:{actual}/"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="puba-studio: %(message)s")
    from puba_render.cli import InputError, _one_torch_thread
    _one_torch_thread()
    try:
        person = load_person(args)
    except (InputError, FileNotFoundError, ValueError) as exc:
        print(f"puba-studio: {exc}", file=sys.stderr)
        return 2
    if args.host not in LOCAL_HOSTS:
        log.warning("listening on %s: anyone who can reach this machine on port %d can use the "
                    "studio and upload files to it", args.host, args.port)
    studio = Studio(person, idle_seconds=60.0 * args.idle_minutes)

    async def run() -> None:
        runner, url = await serve(studio, args.host, args.port)
        print(f"PUBA Studio: open {url} in a browser (Ctrl+C stops)", flush=True)
        try:
            await asyncio.Event().wait()
        finally:
            await runner.cleanup()

    try:
        asyncio.run(run())
    except KeyboardInterrupt:
        pass
    except OSError as exc:
        print(f"puba-studio: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
