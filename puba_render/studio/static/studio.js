// PUBA Studio page: draws the frames the server streams, sends pointer drags back.
// Frames arrive as one binary WebSocket message: a little-endian uint32 header length, the
// JSON state, then the JPEG. The page acknowledges each drawn frame; the server sends the next
// only then. `window.studio` exposes the page's state (the person's keypoints in photo pixels,
// the frame log) for tests and the benchmark.
"use strict";

(function () {
  const HANDLE_R = 14;          // px, the wrist handles' radius (and their grab radius + 8)
  const PUSH_GRAB = 70;         // px, how far from the body a push may start
  const PUSHABLE = ["hip", "r_hip", "l_hip", "spine", "thorax", "l_shoulder", "r_shoulder", "nose", "head"];
  const LOG_MAX = 600;
  const MAX_PATH_POINTS = 4000;  // a longer stroke is thinned to this many (the server takes 6000)

  const frame = document.getElementById("frame");
  const overlay = document.getElementById("overlay");
  const fctx = frame.getContext("2d");
  const octx = overlay.getContext("2d");
  const message = document.getElementById("message");
  const stats = document.getElementById("stats");
  const download = document.getElementById("download");

  const studio = window.studio = {
    connected: false, tab: null, state: null, frames: 0, fps: 0, errors: [],
    log: [],            // {t (performance.now ms), step, r_wrist, thorax, r_target} per drawn frame
    sent: [],           // {t, type} of the last pointer commands sent
    recording: null,    // {url, filename, steps} of the last finished recording
    drag: null,         // the pointer drag in progress: {kind: "wrist"|"push"|"path", ...}
    take: null,         // the take in play: {id, total, paths: {r, l}, chain} (photo px)
    drawing: false,     // whether a press on a hand draws its path (the Draw button)
  };

  function show(text, isError) {
    message.textContent = text || "";
    message.className = isError ? "error" : "";
    if (isError) studio.errors.push(text);
  }

  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(proto + "//" + location.host + "/ws");
  ws.binaryType = "arraybuffer";
  studio.ws = ws;

  function send(msg) {
    if (ws.readyState === WebSocket.OPEN) {
      ws.send(JSON.stringify(msg));
      if (msg.type !== "ack") {
        studio.sent.push({ t: performance.now(), type: msg.type });
        if (studio.sent.length > 50) studio.sent.shift();
      }
    }
  }
  studio.send = send;

  let frameTimes = [];
  ws.onopen = () => { studio.connected = true; show("connected"); };
  ws.onclose = () => {
    studio.connected = false;
    if (!message.classList.contains("error")) show("disconnected from the studio server: reload the page", true);
  };
  ws.onmessage = async (ev) => {
    if (typeof ev.data === "string") { onText(JSON.parse(ev.data)); return; }
    const buf = ev.data;
    const n = new DataView(buf).getUint32(0, true);
    const state = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
    const type = state.image === "png" ? "image/png" : "image/jpeg";
    const bitmap = await createImageBitmap(new Blob([new Uint8Array(buf, 4 + n)], { type }));
    if (frame.width !== bitmap.width || frame.height !== bitmap.height) {
      frame.width = overlay.width = bitmap.width;
      frame.height = overlay.height = bitmap.height;
    }
    fctx.drawImage(bitmap, 0, 0);
    bitmap.close();
    send({ type: "ack" });
    const now = performance.now();
    studio.state = state;
    studio.frames += 1;
    studio.log.push({ t: now, step: state.step, r_wrist: state.keypoints.r_wrist, l_wrist: state.keypoints.l_wrist,
                      thorax: state.keypoints.thorax, r_target: state.targets[0], frame: state.timeline.frame,
                      take: state.take ? state.take.id : null, playing: state.timeline.playing });
    if (studio.log.length > LOG_MAX) studio.log.shift();
    frameTimes.push(now);
    while (frameTimes.length && now - frameTimes[0] > 1000) frameTimes.shift();
    studio.fps = frameTimes.length;
    drawOverlay();
    showTimeline(state);
    showPanels(state);
    if (state.notice && state.notice !== lastNotice) show(state.notice, true);
    lastNotice = state.notice;
    stats.textContent = `${studio.fps} frames/s · step ${state.step} · ${state.mode}` +
      (state.recording ? ` · recording ${(state.recorded_steps / 50).toFixed(1)} s` : "");
  };
  let lastNotice = "";

  function onText(msg) {
    if (msg.type === "hello") {
      studio.tab = msg.tab;
      for (const [id, name] of [["export-track", "track.json"], ["export-keypoints", "keypoints.json"],
                                ["export-photo", "photo.png"]]) {
        document.getElementById(id).href = "/take/" + encodeURIComponent(msg.tab) + "/" + name;
      }
      document.getElementById("detect-label").hidden = !msg.detector;
    } else if (msg.type === "error" || msg.type === "expired") {
      show(msg.message, true);
    } else if (msg.type === "take") {
      studio.take = msg.take;
      document.getElementById("export-track").hidden = !msg.take;
      drawOverlay();
    } else if (msg.type === "recording_busy") {
      show(`writing the video (${(msg.steps / 50).toFixed(1)} s)…`);
    } else if (msg.type === "recording") {
      studio.recording = msg;
      download.href = msg.url;
      download.download = msg.filename;
      download.hidden = false;
      show(`video ready: ${msg.seconds.toFixed(1)} s`);
      download.click();
    }
  }

  // -- drawing over the frame -------------------------------------------------------------
  function handlePos(side) {
    const s = studio.state;
    const d = studio.drag;
    if (d && d.kind === "wrist" && d.wrist === side) return d.point;
    return s.keypoints[side + "_wrist"];
  }

  function drawOverlay() {
    const s = studio.state;
    octx.clearRect(0, 0, overlay.width, overlay.height);
    if (!s) return;
    if (s.mode === "reach") {  // the targets, where a hand is still on its way
      // (the nearest points the hands can reach, towards the handles)
      (s.reach_targets || s.targets).forEach((t, i) => {
        const w = s.keypoints[i === 0 ? "r_wrist" : "l_wrist"];
        if (Math.hypot(t[0] - w[0], t[1] - w[1]) > 6) {
          octx.strokeStyle = "rgba(20,160,60,0.9)"; octx.lineWidth = 2;
          octx.beginPath(); octx.arc(t[0], t[1], 6, 0, 2 * Math.PI); octx.stroke();
        }
      });
    }
    const take = studio.take;
    if (take && s.take && take.id === s.take.id) {
      for (const side of ["r", "l"]) {  // the paths the hands follow (within reach)
        const path = take.paths[side];
        if (path && path.length > 1) polyline(path, "rgba(255,193,7,0.95)", 3);
      }
      take.chain.forEach((t, i) => {  // chained reach targets, numbered
        for (const p of t) {
          octx.strokeStyle = "rgba(20,160,60,0.9)"; octx.lineWidth = 2;
          octx.beginPath(); octx.arc(p[0], p[1], 7, 0, 2 * Math.PI); octx.stroke();
        }
        octx.fillStyle = "rgba(20,120,40,1)"; octx.font = "bold 12px system-ui";
        for (const p of t) octx.fillText(String(i + 1), p[0] + 8, p[1] - 8);
      });
    }
    const d = studio.drag;
    if (d && d.kind === "path" && d.points.length > 1) polyline(d.points, "rgba(255,111,0,0.9)", 3);
    const faint = s.mode === "take" ? 0.4 : 1.0;  // in a take the handles step back
    for (const side of ["r", "l"]) {
      const p = handlePos(side);
      octx.fillStyle = side === "r" ? `rgba(21,101,192,${0.55 * faint})` : `rgba(0,150,200,${0.45 * faint})`;
      octx.strokeStyle = "#fff"; octx.lineWidth = 2;
      octx.beginPath(); octx.arc(p[0], p[1], HANDLE_R, 0, 2 * Math.PI); octx.fill(); octx.stroke();
    }
    if (s.preview) {  // the points the Track policy sees: the next one, then its preview
      for (let w = 0; w < 2; w++) {
        s.preview.forEach((pt, k) => {
          const p = pt[w];
          octx.fillStyle = k === 0 ? "rgba(230,81,0,1)" : "rgba(230,81,0,0.55)";
          octx.beginPath(); octx.arc(p[0], p[1], k === 0 ? 4 : 3, 0, 2 * Math.PI); octx.fill();
        });
      }
    }
    if (s.push) arrow(s.push.point, s.push.vector);
  }

  function polyline(points, colour, width) {
    octx.strokeStyle = colour; octx.lineWidth = width; octx.lineJoin = "round";
    octx.beginPath(); octx.moveTo(points[0][0], points[0][1]);
    for (let i = 1; i < points.length; i++) octx.lineTo(points[i][0], points[i][1]);
    octx.stroke();
  }

  function arrow(p, v) {
    const len = Math.hypot(v[0], v[1]);
    if (len < 1) return;
    const q = [p[0] + v[0], p[1] + v[1]];
    const ux = v[0] / len, uy = v[1] / len;
    octx.strokeStyle = octx.fillStyle = "#d32f2f"; octx.lineWidth = 4;
    octx.beginPath(); octx.moveTo(p[0], p[1]); octx.lineTo(q[0] - 10 * ux, q[1] - 10 * uy); octx.stroke();
    octx.beginPath(); octx.moveTo(q[0], q[1]);
    octx.lineTo(q[0] - 16 * ux - 8 * uy, q[1] - 16 * uy + 8 * ux);
    octx.lineTo(q[0] - 16 * ux + 8 * uy, q[1] - 16 * uy - 8 * ux);
    octx.closePath(); octx.fill();
  }

  // -- pointer -----------------------------------------------------------------------------
  function photoPoint(ev) {
    const r = overlay.getBoundingClientRect();
    return [(ev.clientX - r.left) * overlay.width / r.width, (ev.clientY - r.top) * overlay.height / r.height];
  }

  function nearestHand(p) {
    const s = studio.state;
    const choice = document.getElementById("hand").value;
    if (choice === "r" || choice === "l") return choice;
    const dr = Math.hypot(p[0] - s.keypoints.r_wrist[0], p[1] - s.keypoints.r_wrist[1]);
    const dl = Math.hypot(p[0] - s.keypoints.l_wrist[0], p[1] - s.keypoints.l_wrist[1]);
    return dr <= dl ? "r" : "l";
  }

  overlay.addEventListener("pointerdown", (ev) => {
    const s = studio.state;
    if (!s) return;
    const p = photoPoint(ev);
    if (p[0] >= s.width) return;  // the second panel only watches
    if (ev.shiftKey) {  // a chained reach target for a hand, played after those placed
      send({ type: "chain", wrist: nearestHand(p), x: p[0], y: p[1] });
      return;
    }
    for (const side of ["r", "l"]) {
      const h = s.keypoints[side + "_wrist"];
      if (Math.hypot(p[0] - h[0], p[1] - h[1]) <= HANDLE_R + 8) {
        overlay.setPointerCapture(ev.pointerId);
        if (studio.drawing) {
          studio.drag = { kind: "path", wrist: side, points: [p], times: [performance.now()] };
          drawOverlay();
          return;
        }
        studio.drag = { kind: "wrist", wrist: side, point: p };
        send({ type: "target", wrist: side, x: p[0], y: p[1] });
        return;
      }
    }
    const near = Math.min(...PUSHABLE.map((k) => Math.hypot(p[0] - s.keypoints[k][0], p[1] - s.keypoints[k][1])));
    if (near <= PUSH_GRAB) {
      studio.drag = { kind: "push", start: p, point: p };
      overlay.setPointerCapture(ev.pointerId);
      send({ type: "push_start", x: p[0], y: p[1] });
    }
  });

  overlay.addEventListener("pointermove", (ev) => {
    const d = studio.drag;
    if (!d) return;
    const s = studio.state;
    if (d.kind === "path") {  // every pointer sample (coalesced ones too), off the photo too
      const evs = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [];
      for (const e of (evs.length ? evs : [ev])) {
        d.points.push(photoPoint(e));
        d.times.push(e.timeStamp || performance.now());
      }
      drawOverlay();
      return;
    }
    const p = photoPoint(ev);
    p[0] = Math.max(0, Math.min(s.width - 1, p[0]));
    p[1] = Math.max(0, Math.min(s.height - 1, p[1]));
    d.point = p;
    if (d.kind === "wrist") send({ type: "target", wrist: d.wrist, x: p[0], y: p[1] });
    else send({ type: "push_move", x: p[0], y: p[1] });
    drawOverlay();
  });

  function sendPath(d) {
    let idx = d.points.map((_, i) => i);
    if (idx.length > MAX_PATH_POINTS) {  // thinned evenly, the last point kept
      const k = (idx.length - 1) / (MAX_PATH_POINTS - 1);
      idx = Array.from({ length: MAX_PATH_POINTS }, (_, i) => Math.round(i * k));
    }
    const t0 = d.times[0];
    const points = idx.map((i) => [d.points[i][0], d.points[i][1], d.times[i] - t0]);
    studio.pathSent = performance.now();
    send({ type: "path", wrist: d.wrist, points });
  }
  studio.sendPath = (wrist, points) => {  // for tests: a stroke of [x, y, t ms] points
    studio.pathSent = performance.now();
    send({ type: "path", wrist, points });
  };

  function endDrag() {
    const d = studio.drag;
    studio.drag = null;
    if (d && d.kind === "push") send({ type: "push_end" });
    if (d && d.kind === "path") sendPath(d);
    drawOverlay();
  }
  overlay.addEventListener("pointerup", endDrag);
  overlay.addEventListener("pointercancel", endDrag);

  // -- the timeline and the panels ----------------------------------------------------------
  const scrub = document.getElementById("scrub");
  const playButton = document.getElementById("play");
  let scrubbing = false;
  function showTimeline(s) {
    const tl = s.timeline;
    if (!scrubbing) {
      // A take's scrubber spans the whole take; frames not made yet are out of reach.
      scrub.min = tl.first; scrub.max = tl.total === null ? tl.last : tl.total; scrub.value = tl.frame;
    }
    playButton.textContent = tl.playing ? "Pause" : "Play";
    const total = tl.total === null ? "" : ` / ${(tl.total / 50).toFixed(2)} s`;
    document.getElementById("time").textContent =
      `${(tl.frame / 50).toFixed(2)} s${total}` + (s.take ? " · take" : " · live");
  }
  function showPanels(s) {
    const box = document.getElementById("panel-names");
    const names = s.world_names.join("|");
    if (box.dataset.names === names) return;
    box.dataset.names = names;
    box.innerHTML = "";
    s.world_names.forEach((name, i) => {
      const span = document.createElement("span");
      span.className = "panel-name";
      span.dataset.world = s.worlds[i];
      span.textContent = name;
      span.style.left = (i * s.width + 6) + "px";
      box.appendChild(span);
    });
    document.getElementById("world").value = s.world;
  }
  scrub.addEventListener("input", () => { scrubbing = true; send({ type: "seek", frame: Number(scrub.value) }); });
  scrub.addEventListener("change", () => { scrubbing = false; });
  playButton.onclick = () => send({ type: studio.state && studio.state.timeline.playing ? "pause" : "play" });
  document.getElementById("restart").onclick = () => send({ type: "restart" });
  document.getElementById("world").onchange = (ev) => send({ type: "world", world: ev.target.value });
  document.getElementById("speed").onchange = (ev) => send({ type: "speed", speed: Number(ev.target.value) });
  const drawButton = document.getElementById("draw");
  drawButton.onclick = () => {
    studio.drawing = !studio.drawing;
    drawButton.classList.toggle("toggled", studio.drawing);
  };

  // -- buttons -----------------------------------------------------------------------------
  const ragdoll = document.getElementById("ragdoll");
  document.getElementById("let-go").onclick = () => send({ type: "let_go", mode: ragdoll.checked ? "all" : "arms" });
  document.getElementById("reset").onclick = () => send({ type: "reset" });
  const sbs = document.getElementById("side-by-side");
  sbs.onclick = () => {
    const on = !sbs.classList.contains("toggled");
    sbs.classList.toggle("toggled", on);
    send({ type: "side_by_side", on });
  };
  const rec = document.getElementById("record");
  rec.onclick = () => {
    const on = !rec.classList.contains("on");
    rec.classList.toggle("on", on);
    rec.textContent = on ? "Stop recording" : "Record";
    if (on) { download.hidden = true; show("recording…"); }
    send({ type: "record", on });
  };

  // -- upload ------------------------------------------------------------------------------
  document.getElementById("upload").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = new FormData(ev.target);
    if (!document.getElementById("photo").files.length) { show("choose a photo first", true); return; }
    show("uploading…");
    try {
      const resp = await fetch("/upload?tab=" + encodeURIComponent(studio.tab), { method: "POST", body: form });
      let body = {};
      try { body = await resp.json(); } catch (e) { body = { error: `the server answered ${resp.status}` }; }
      if (!resp.ok || body.error) show("upload refused: " + (body.error || resp.status), true);
      else {
        show(`now animating the uploaded photo (${body.width}×${body.height}` +
             (body.mask ? ", with its person mask)" : ")"));
        sbs.classList.remove("toggled");
      }
    } catch (e) {
      show("upload failed: " + e, true);
    }
  });
})();
