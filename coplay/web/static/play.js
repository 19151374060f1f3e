// coplay serve: the browser seat.
//
// Connects to /ws/{session}/{seat}, draws the tray from the server's state stream and
// sends this person's handheld tray angle about their seat's axis (the "intent").
//
// For tests, window.coplay = { phase, lastState, live, intent, sent, stats }:
//   phase      the last phase from the server ("waiting", "playing", ...), null before one
//   lastState  the last "state" message received, null before one
//   live       the input in use: "keyboard", "mouse", "touch", "gamepad", "tilt", or null
//   intent     the current intent (rad), what the next intent message carries
//   sent       how many intent messages were sent
//   stats      { framesDrawn, states }: animation frames drawn, state messages received

const coplay = { phase: null, lastState: null, live: null, intent: 0, sent: 0, stats: { framesDrawn: 0, states: 0 } };
window.coplay = coplay;

// ---------------------------------------------------------------- constants

const VISUAL_GAIN = 3;          // 0.1 rad is hard to see: tilts are drawn three times larger
const RENDER_DELAY_S = 0.06;    // draw 3 states (at 50 Hz) behind the server so one lies on each side
const MAX_LERP_GAP_S = 0.25;    // states further apart (a pause between trials) are not blended
const OFFSET_WINDOW = 150;      // the clock offset is the minimum over the last 3 s of states
const BACKOFF_MS = { first: 500, max: 5000 };
const EVENT_SEND_GAP_MS = 10;   // an input event is sent at once if the last message is older than this
const RATE_HEADROOM = 0.8;      // intents use 80% of max_messages_per_s, leaving room for pongs and readies
const HEARTBEAT_CHECK_MS = 20;
const DEADZONE = 0.08;
const DRAG_FULL_SCALE = 0.3;    // a drag of 30% of the canvas's smaller side gives max_intent
const TILT_TAKEOVER_RAD = 0.01; // a tilt this far from where it was when another input took over
const CAMERA_PITCH = 55 * Math.PI / 180;
const LIGHT = normalize([-0.35, -0.45, 0.82]); // from the front left, above (world frame)
const DEG = 180 / Math.PI;

// Close codes after which reconnecting cannot help, with what to say when the server gives no reason.
const FINAL_CLOSES = new Map([
  [4004, "Unknown session"],
  [4401, "Bad or missing token"],
  [4409, "This seat was opened in another window"],
  [1008, "The server refused this page"],
  [1009, "A message was too big"],
]);

// Per seat: key -> direction, the screen axis of a drag and the stick axis (both positive
// right/down, like the keys), and the DeviceOrientation angle that is the handheld angle.
const SEATS = {
  tilt_y: {
    keys: { ArrowRight: 1, d: 1, ArrowLeft: -1, a: -1 },
    screenAxis: "x", padAxis: 0, tiltAngle: "gamma",
    hint: "You tilt the tray left–right: ←/→ or A/D, drag sideways, gamepad stick, or phone tilt.",
  },
  tilt_x: {
    keys: { ArrowDown: 1, s: 1, ArrowUp: -1, w: -1 },
    screenAxis: "y", padAxis: 1, tiltAngle: "beta",
    hint: "You tilt the tray up–down: ↑/↓ or W/S, drag up or down, gamepad stick, or phone tilt.",
  },
};

const COLORS = {
  background: "#f2f0eb",
  wood: [233, 208, 160],
  woodEdge: [196, 163, 112],
  wall: [78, 66, 58],
  wallTop: [134, 117, 102],
  hole: "#231b15",
  holeRim: "#8a6a45",
  axis: "rgba(47, 111, 214, 0.85)",
  label: "#33404d",
  shadow: "rgba(40, 30, 20, 0.22)",
};

// ---------------------------------------------------------------- page state

const [, , sessionPart, seatPart] = location.pathname.split("/");
const el = {};
for (const id of ["trial", "clock", "score", "stage", "view", "conn", "overlay", "message", "count",
  "start", "toast", "status", "input-line", "level", "use-tilt", "hint"]) {
  el[id] = document.getElementById(id);
}
const ctx = el.view.getContext("2d");

const app = {
  seat: seatPart ? decodeURIComponent(seatPart) : "tilt_y",
  maze: null,
  // The welcome's: how intents are made and how often they may be sent. Until it comes the page holds level.
  input: { max_intent: 0, hand_rate: 0, max_messages_per_s: 1, heartbeat_s: 1 },
  countdown: null,  // the welcome's: the beeps before a trial
  trials: null,
  phaseTrial: null,
  readySent: false,
  ws: null,
  welcomed: false,
  retries: 0,
  stopped: false,
};
const states = [];       // recent state messages, oldest first
const offsets = [];      // recent (page receive time - server t), s
const send = { at: -Infinity, angle: NaN };
const keys = new Map();  // held key -> direction
const ramp = { at: performance.now() };
const drag = { id: null, start: 0, last: 0 };
const pad = { active: false, buttonDown: false };
const tilt = { raw: null, zero: 0, ref: 0, wanted: false };
const audio = { ctx: null };
const view = { width: 0, height: 0, dpr: 1, f: 1, cx: 0, cy: 0 };
let scene = null;
let toastTimer = 0;
let countTimers = [];

const seatInfo = () => SEATS[app.seat] ?? SEATS.tilt_y;
const pageMs = (perfMs = performance.now()) => performance.timeOrigin + perfMs;

// ---------------------------------------------------------------- small maths

function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }
function normalize(v) { const n = Math.hypot(...v) || 1; return v.map((c) => c / n); }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function mean(points) { return [0, 1, 2].map((i) => points.reduce((s, p) => s + p[i], 0) / points.length); }
function clampIntent(v) { return clamp(v, -app.input.max_intent, app.input.max_intent); }
function signedDeg(rad) { return `${rad >= 0 ? "+" : "−"}${Math.abs(rad * DEG).toFixed(1)}°`; }

// R = Rx(a) Ry(b): the tray's rotation (tray frame -> world frame).
function rotate(p, a, b) {
  const x = p[0] * Math.cos(b) + p[2] * Math.sin(b);
  const z = -p[0] * Math.sin(b) + p[2] * Math.cos(b);
  return [x, p[1] * Math.cos(a) - z * Math.sin(a), p[1] * Math.sin(a) + z * Math.cos(a)];
}

// R^T = Ry(-b) Rx(-a): world frame -> tray frame.
function unrotate(p, a, b) {
  const y = p[1] * Math.cos(a) + p[2] * Math.sin(a);
  const z = -p[1] * Math.sin(a) + p[2] * Math.cos(a);
  return [p[0] * Math.cos(b) - z * Math.sin(b), y, p[0] * Math.sin(b) + z * Math.cos(b)];
}

// ---------------------------------------------------------------- connection

function socketUrl() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  return `${scheme}://${location.host}/ws/${sessionPart}/${seatPart}${location.search}`;
}

function connect() {
  const ws = new WebSocket(socketUrl());
  app.ws = ws;
  ws.onmessage = (e) => handleMessage(e.data);
  ws.onclose = (e) => handleClose(e);
}

function handleClose(e) {
  app.ws = null;
  app.welcomed = false;
  el.start.hidden = true; // a ready could not be sent; the next welcome and phase bring it back
  const final = FINAL_CLOSES.get(e.code);
  if (final !== undefined) {
    app.stopped = true;
    showFatal(e.reason || final);
    return;
  }
  showConnection("connection lost: reconnecting");
  const delay = Math.min(BACKOFF_MS.max, BACKOFF_MS.first * 2 ** app.retries);
  app.retries += 1;
  setTimeout(connect, delay);
}

function sendMessage(msg) {
  if (!app.ws || app.ws.readyState !== WebSocket.OPEN) return false;
  app.ws.send(JSON.stringify(msg));
  return true;
}

function handleMessage(text) {
  let msg;
  try {
    msg = JSON.parse(text);
  } catch {
    console.warn("coplay: a message that is not JSON", text);
    return;
  }
  const handler = HANDLERS[msg.type];
  if (handler) handler(msg);
  else console.warn("coplay: unknown message type", msg.type);
}

const HANDLERS = {
  welcome: onWelcome,
  state: onState,
  phase: onPhase,
  cue: onCue,
  status: (msg) => setText(el.status, msg.line ?? ""),
  ping: (msg) => sendMessage({ type: "pong", id: msg.id, t: pageMs() }),
  error: onError,
};

function onWelcome(msg) {
  app.welcomed = true;
  app.retries = 0;
  app.seat = msg.seat ?? app.seat;
  app.maze = msg.maze;
  app.input = msg.input;
  app.countdown = msg.countdown;
  app.trials = msg.trials;
  states.length = 0;  // a new connection may be a new server: its clock and states start afresh
  offsets.length = 0;
  scene = buildScene(msg.maze);
  fitView();
  showConnection(null);
  showSeat(msg);
  sendIntent(pageMs());  // the server learns the current angle at once
}

function onState(msg) {
  coplay.stats.states += 1;
  coplay.lastState = msg;
  offsets.push(pageMs() / 1000 - msg.t);
  if (offsets.length > OFFSET_WINDOW) offsets.shift();
  states.push(msg);
  while (states.length > 2 && states[1].t < msg.t - 1) states.shift();
}

function onPhase(msg) {
  coplay.phase = msg.phase;
  app.phaseTrial = msg.trial;
  if (msg.trials !== undefined) app.trials = msg.trials;
  app.readySent = false;
  if (msg.phase !== "countdown") clearCount();
  if (!app.stopped) showPhase(msg.phase, msg.message ?? "");
}

function onCue(msg) {
  if (msg.kind === "countdown" && app.countdown) playCountdown(app.countdown);
  else if (msg.kind === "end") beep(660, 0.3, 0);
}

function onError(msg) {
  console.error("coplay: server error", msg.error, msg.detail);
  toast(`Server: ${msg.error}${msg.detail ? ` (${msg.detail})` : ""}`);
}

// ---------------------------------------------------------------- page text

function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

function showConnection(text) {
  el.conn.hidden = !text;
  el.conn.classList.toggle("fatal", false);
  if (text) setText(el.conn, text);
}

function showFatal(text) {
  el.conn.hidden = false;
  el.conn.classList.add("fatal");
  setText(el.conn, "disconnected");
  el.message.classList.add("fatal");
  setText(el.message, text);
  el.start.hidden = true;
}

function showPhase(phase, message) {
  setText(el.message, message);
  el.overlay.classList.toggle("playing", phase === "playing");
  el.start.hidden = !canReady();
}

function showSeat(welcome) {
  const partner = welcome.partner ? ` Partner: ${welcome.partner}.` : "";
  setText(el.hint, `${seatInfo().hint}${partner}`);
}

function toast(text) {
  setText(el.toast, text);
  el.toast.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { el.toast.hidden = true; }, 4000);
}

// The bar and the input panel, refreshed each frame (setText skips unchanged text).
function updateHud() {
  const trial = app.phaseTrial ?? coplay.lastState?.trial;
  const of = app.trials ? ` of ${app.trials}` : "";
  setText(el.trial, trial == null ? "" : `Trial ${Math.min(trial + 1, app.trials ?? Infinity)}${of}`);
  const s = coplay.lastState;
  const playing = coplay.phase === "playing" && s && app.maze;
  const framesLeft = playing ? Math.max(0, app.maze.max_frames - s.frame) : 0;
  setText(el.clock, playing ? `${(framesLeft * app.maze.frame_duration).toFixed(1)} s` : "");
  setText(el.score, playing ? `score ${framesLeft}` : "");
  const zero = coplay.live === "tilt" ? tilt.zero : 0;
  const live = coplay.live ? `input: ${coplay.live} · zero ${signedDeg(zero)} · intent ${signedDeg(coplay.intent)}` : "input: none yet";
  setText(el["input-line"], live);
}

// ---------------------------------------------------------------- ready and audio

function canReady() {
  return (coplay.phase === "waiting" || coplay.phase === "rest") && !app.readySent && !app.stopped;
}

function ready() {
  unlockAudio(); // for the gamepad button; keys and taps unlock in their own listeners
  if (!canReady() || !sendMessage({ type: "ready" })) return;
  app.readySent = true;
  el.start.hidden = true;
}

// Browsers only start audio from a user gesture: the first key or tap creates the context.
// (A cue before any gesture, after a reload mid-session, tries anyway and may stay silent.)
function unlockAudio() {
  try {
    const Context = window.AudioContext ?? window.webkitAudioContext;
    if (!audio.ctx && Context) audio.ctx = new Context();
    if (audio.ctx?.state === "suspended") audio.ctx.resume().catch(() => {});
  } catch (err) {
    console.warn("coplay: no audio", err);
  }
}

function beep(freq, duration, delay) {
  if (!audio.ctx) unlockAudio();
  const ac = audio.ctx;
  if (!ac) return;
  try {
    const start = ac.currentTime + delay;
    const osc = ac.createOscillator();
    const gain = ac.createGain();
    osc.frequency.value = freq;
    // Short ramps in and out: a square-edged tone clicks.
    gain.gain.setValueAtTime(0, start);
    gain.gain.linearRampToValueAtTime(0.3, start + 0.01);
    gain.gain.setValueAtTime(0.3, start + duration - 0.02);
    gain.gain.linearRampToValueAtTime(0, start + duration);
    osc.connect(gain).connect(ac.destination);
    osc.start(start);
    osc.stop(start + duration);
  } catch (err) {
    console.warn("coplay: beep failed", err);
  }
}

// The beeps, with the count shown as well for whoever cannot hear them.
function playCountdown({ beeps, gap, beep_s: length }) {
  clearCount();
  for (let i = 0; i < beeps; i += 1) {
    beep(880, length, i * gap);
    countTimers.push(setTimeout(() => setText(el.count, String(beeps - i)), i * gap * 1000));
  }
  countTimers.push(setTimeout(clearCount, beeps * gap * 1000));
}

function clearCount() {
  countTimers.forEach(clearTimeout);
  countTimers = [];
  setText(el.count, "");
}

// ---------------------------------------------------------------- sending the intent

function minSendGapMs() {
  return 1000 / (app.input.max_messages_per_s * RATE_HEADROOM);
}

function sendIntent(tMs) {
  if (!app.welcomed) return;
  let angle = coplay.intent;
  if (!Number.isFinite(angle)) {
    console.warn("coplay: the intent was not a number; sending level (0)");
    toast("Input gave no valid angle: sent level (0)");
    angle = coplay.intent = 0;
  }
  angle = clampIntent(angle);
  if (!sendMessage({ type: "intent", angle, t: tMs, device: coplay.live ?? "keyboard" })) return;
  coplay.sent += 1;
  send.at = performance.now();
  send.angle = angle;
}

// After an input event: send now unless a message went out very recently (the frame loop follows up).
function sendForEvent(e) {
  if (performance.now() - send.at > Math.max(EVENT_SEND_GAP_MS, minSendGapMs())) sendIntent(pageMs(e.timeStamp));
}

// Once per animation frame: send if the angle changed (NaN counts as a change).
function sendIfChanged(nowMs) {
  const changed = !(Math.abs(coplay.intent - send.angle) <= 1e-6);
  if (changed && nowMs - send.at >= minSendGapMs()) sendIntent(pageMs(nowMs));
}

function heartbeat() {
  const now = performance.now();
  if (now - send.at >= app.input.heartbeat_s * 1000) sendIntent(pageMs(now));
}

// ---------------------------------------------------------------- inputs

// Makes `device` the live input. Tilt must then move TILT_TAKEOVER_RAD from here to win back.
function use(device) {
  coplay.live = device;
  if (device !== "tilt" && tilt.raw !== null) tilt.ref = tilt.raw;
}

function keyDirection() {
  let sum = 0;
  for (const dir of keys.values()) sum += dir;
  return clamp(sum, -1, 1);
}

// Keyboard (and a released drag) move the intent at hand_rate, toward full tilt or back to level.
function advanceRamp(nowMs) {
  const dt = Math.max(0, nowMs - ramp.at) / 1000;
  ramp.at = Math.max(ramp.at, nowMs);
  let target = null;
  if (coplay.live === "keyboard") target = keyDirection() * app.input.max_intent;
  else if ((coplay.live === "mouse" || coplay.live === "touch") && drag.id === null) target = 0;
  if (target === null) return;
  const step = app.input.hand_rate * dt;
  coplay.intent = clampIntent(coplay.intent + clamp(target - coplay.intent, -step, step));
}

function normalKey(e) {
  return e.key.length === 1 ? e.key.toLowerCase() : e.key;
}

function onKeyDown(e) {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const key = normalKey(e);
  const dir = seatInfo().keys[key];
  if (key === " " || key === "Enter") {
    e.preventDefault();
    if (!e.repeat) ready();
  } else if (key === "l") {
    levelNow();
  } else if (dir !== undefined || key.startsWith("Arrow")) {
    e.preventDefault(); // all arrows: the page must not scroll
    if (dir === undefined || e.repeat) return;
    advanceRamp(e.timeStamp);
    keys.set(key, dir);
    use("keyboard");
    sendForEvent(e);
  }
}

function onKeyUp(e) {
  const key = normalKey(e);
  if (!keys.has(key)) return;
  e.preventDefault();
  advanceRamp(e.timeStamp);
  keys.delete(key);
  sendForEvent(e);
}

function releaseAllKeys() {
  advanceRamp(performance.now());
  keys.clear();
}

// The pointer's position along the seat's screen axis (px, positive right or down).
function dragPosition(e) {
  return seatInfo().screenAxis === "x" ? e.clientX : e.clientY;
}

function pointerDevice(e) {
  return e.pointerType === "mouse" ? "mouse" : "touch"; // a pen drags like a finger
}

function onPointerDown(e) {
  if (drag.id !== null || (e.pointerType === "mouse" && e.button !== 0)) return;
  e.preventDefault();
  el.view.setPointerCapture(e.pointerId);
  drag.id = e.pointerId;
  drag.start = drag.last = dragPosition(e);
  coplay.intent = 0;
  use(pointerDevice(e));
  sendForEvent(e);
}

function onPointerMove(e) {
  if (e.pointerId !== drag.id) return;
  const fullScale = DRAG_FULL_SCALE * Math.min(view.width, view.height);
  drag.last = dragPosition(e);
  const moved = (drag.last - drag.start) / fullScale;
  coplay.intent = clampIntent(moved * app.input.max_intent);
  use(pointerDevice(e));
  sendForEvent(e);
}

function onPointerUp(e) {
  if (e.pointerId !== drag.id) return;
  drag.id = null;
  ramp.at = e.timeStamp; // the return to level starts at the release
  sendForEvent(e);
}

function firstGamepad() {
  const pads = navigator.getGamepads?.() ?? [];
  return Array.from(pads).find((p) => p && p.connected) ?? null;
}

function pollGamepad() {
  const gp = firstGamepad();
  pad.active = false; // a pad unplugged mid-push must not keep holding the input
  if (!gp) return;
  const value = gp.axes[seatInfo().padAxis] ?? 0;
  pad.active = Math.abs(value) > DEADZONE;
  if (pad.active) use("gamepad");
  if (coplay.live === "gamepad") coplay.intent = clampIntent(pad.active ? value * app.input.max_intent : 0);
  const pressed = Boolean(gp.buttons[0]?.pressed);
  if (pressed && !pad.buttonDown) ready();
  pad.buttonDown = pressed;
}

function otherInputHeld() {
  return keys.size > 0 || drag.id !== null || pad.active;
}

function onOrientation(e) {
  if (e.beta == null || e.gamma == null) return;
  tilt.raw = e[seatInfo().tiltAngle] / DEG;
  if (tilt.wanted) {
    tilt.wanted = false;
    tilt.zero = tilt.raw;
    use("tilt");
  } else if (coplay.live !== "tilt" && !otherInputHeld() && Math.abs(tilt.raw - tilt.ref) > TILT_TAKEOVER_RAD) {
    use("tilt");
  }
  if (coplay.live !== "tilt") return;
  coplay.intent = clampIntent(tilt.raw - tilt.zero);
  sendForEvent(e);
}

// "Use phone tilt": ask permission where the browser wants it (iOS), then take the current pose as level.
async function enableTilt() {
  const Orientation = window.DeviceOrientationEvent;
  if (typeof Orientation?.requestPermission === "function") {
    try {
      if ((await Orientation.requestPermission()) !== "granted") {
        toast("Phone tilt was not allowed");
        return;
      }
    } catch (err) {
      toast(`Phone tilt is not available: ${err.message ?? err}`);
      return;
    }
  }
  tilt.wanted = true;
  setTimeout(() => { if (tilt.raw === null) toast("No tilt sensor: this device reports no orientation"); }, 1500);
}

function setupTiltButton() {
  const button = el["use-tilt"];
  if (!window.isSecureContext) {
    button.disabled = true;
    button.textContent = "Phone tilt needs https (serve with --tls)";
  } else if (!window.DeviceOrientationEvent) {
    button.disabled = true;
    button.textContent = "No phone tilt here";
  }
}

// Level: tilt takes its current pose as level; the other inputs go back to level.
function levelNow() {
  if (coplay.live === "tilt" && tilt.raw !== null) {
    tilt.zero = tilt.raw;
  } else if (drag.id !== null) {
    drag.start = drag.last; // the drag goes on from level
  }
  coplay.intent = 0;
}

// ---------------------------------------------------------------- the state to draw

function serverNow(nowMs) {
  const offset = offsets.length ? Math.min(...offsets) : 0;
  return pageMs(nowMs) / 1000 - offset;
}

// The state at (server now - RENDER_DELAY_S), blended between the two states around it.
function renderState(nowMs) {
  if (!states.length) return null;
  const t = serverNow(nowMs) - RENDER_DELAY_S;
  let i = states.length - 1;
  while (i > 0 && states[i].t > t) i -= 1;
  const a = states[i];
  const b = states[i + 1];
  if (!b || t <= a.t) return a.s;
  if (b.t - a.t > MAX_LERP_GAP_S || b.trial !== a.trial) return a.s;
  const w = (t - a.t) / (b.t - a.t);
  return a.s.map((v, k) => v + (b.s[k] - v) * w);
}

// ---------------------------------------------------------------- the scene

// A box from its floor outline (4 corners, tray frame) and its height range.
function box(outline, z0, z1) {
  return [...outline.map(([x, y]) => [x, y, z0]), ...outline.map(([x, y]) => [x, y, z1])];
}

function rect(x0, y0, x1, y1) {
  return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
}

function segmentOutline([x0, y0, x1, y1], thickness) {
  const len = Math.hypot(x1 - x0, y1 - y0) || 1;
  const nx = (-(y1 - y0) / len) * thickness / 2;
  const ny = ((x1 - x0) / len) * thickness / 2;
  return [[x0 - nx, y0 - ny], [x1 - nx, y1 - ny], [x1 + nx, y1 + ny], [x0 + nx, y0 + ny]];
}

function buildScene(maze) {
  const h = maze.half_size;
  const b = maze.border_thickness;
  const top = maze.wall_height;
  const o = h + b;
  return {
    base: box(rect(-o, -o, o, o), -0.5 * b, 0),
    // inward: the wall's inward normal; the camera sees its inner face when inward . cam + h > 0
    borders: [
      { corners: box(rect(-o, h, o, o), 0, top), inward: [0, -1] },
      { corners: box(rect(-o, -o, o, -h), 0, top), inward: [0, 1] },
      { corners: box(rect(-o, -h, -h, h), 0, top), inward: [1, 0] },
      { corners: box(rect(h, -h, o, h), 0, top), inward: [-1, 0] },
    ],
    inner: maze.walls.map((seg) => ({ seg, corners: box(segmentOutline(seg, maze.inner_wall_thickness), 0, top) })),
  };
}

// ---------------------------------------------------------------- projection

function camera() {
  const dist = 5 * (app.maze?.half_size ?? 0.25); // far enough for a gentle perspective
  const c = Math.cos(CAMERA_PITCH);
  const s = Math.sin(CAMERA_PITCH);
  return { pos: [0, -dist * c, dist * s], fwd: [0, c, -s], up: [0, s, c] };
}

function project(p, cam = camera()) {
  const q = sub(p, cam.pos);
  const depth = dot(q, cam.fwd);
  return [view.cx + (view.f * q[0]) / depth, view.cy - (view.f * dot(q, cam.up)) / depth, depth];
}

// Scale and centre so the tray fits the canvas at any tilt it can show.
function fitView() {
  if (!scene) return;
  const m = VISUAL_GAIN * app.maze.max_angle;
  const cam = camera();
  Object.assign(view, { f: 1, cx: 0, cy: 0 });
  const xs = [];
  const ys = [];
  for (const a of [-m, 0, m]) {
    for (const b of [-m, 0, m]) {
      for (const p of [...scene.base, ...scene.borders[0].corners, ...scene.borders[1].corners]) {
        const [x, y] = project(rotate(p, a, b), cam);
        xs.push(x);
        ys.push(y);
      }
    }
  }
  const pad = Math.max(8, 0.03 * Math.min(view.width, view.height));
  const w = Math.max(...xs) - Math.min(...xs);
  const h = Math.max(...ys) - Math.min(...ys);
  const f = Math.min((view.width - 2 * pad) / w, (view.height - 2 * pad) / h);
  view.f = Math.max(f, 1);
  view.cx = view.width / 2 - (view.f * (Math.max(...xs) + Math.min(...xs))) / 2;
  view.cy = view.height / 2 - (view.f * (Math.max(...ys) + Math.min(...ys))) / 2;
}

function resize() {
  const rect = el.stage.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  view.dpr = dpr;
  view.width = rect.width;
  view.height = rect.height;
  el.view.width = Math.round(rect.width * dpr);
  el.view.height = Math.round(rect.height * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  fitView();
}

// ---------------------------------------------------------------- drawing

function shade(rgb, normal) {
  const light = 0.62 + 0.38 * Math.max(0, dot(normal, LIGHT));
  return `rgb(${rgb.map((c) => Math.round(c * light)).join(",")})`;
}

function fillPolygon(points, color) {
  ctx.beginPath();
  points.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.closePath();
  ctx.fillStyle = color;
  ctx.fill();
  ctx.strokeStyle = color; // covers the hairline seams between neighbouring faces
  ctx.lineWidth = 0.75;
  ctx.stroke();
}

const BOX_FACES = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]];

// The faces of a box that face the camera, each lit by its normal (tray frame corners, angles a, b).
function drawBox(corners, rgb, pose, topRgb = rgb) {
  const world = corners.map((p) => rotate(p, pose.a, pose.b));
  const centre = mean(world);
  BOX_FACES.forEach((face, i) => {
    const pts = face.map((k) => world[k]);
    const faceCentre = mean(pts);
    const normal = normalize(sub(faceCentre, centre));
    if (dot(normal, sub(pose.cam.pos, faceCentre)) <= 0) return;
    fillPolygon(pts.map((p) => project(p, pose.cam)), shade(i === 1 ? topRgb : rgb, normal));
  });
}

// A circle lying on the tray floor, as a screen polygon.
function floorCircle(cx, cy, r, pose, z = 0.0005) {
  const pts = [];
  for (let i = 0; i < 32; i += 1) {
    const t = (i / 32) * 2 * Math.PI;
    pts.push(project(rotate([cx + r * Math.cos(t), cy + r * Math.sin(t), z], pose.a, pose.b), pose.cam));
  }
  return pts;
}

function floorPoint(x, y, pose) {
  return project(rotate([x, y, 0.0005], pose.a, pose.b), pose.cam);
}

function drawHole(pose) {
  const [gx, gy] = app.maze.goal;
  const pts = floorCircle(gx, gy, app.maze.goal_radius, pose);
  fillPolygon(pts, COLORS.hole);
  ctx.strokeStyle = COLORS.holeRim;
  ctx.lineWidth = 1.5;
  ctx.stroke();
}

function fontPx() {
  return clamp(0.032 * Math.min(view.width, view.height), 12, 20);
}

function label(text, x, y, align = "center") {
  ctx.font = `600 ${fontPx()}px system-ui, sans-serif`;
  ctx.textAlign = align;
  ctx.textBaseline = "middle";
  ctx.fillStyle = COLORS.label;
  ctx.fillText(text, x, y);
}

// An arrow on the floor, with its text just beyond the tip (in screen space, so it stays upright).
function arrow(from, to, text, pose) {
  const a = floorPoint(...from, pose);
  const b = floorPoint(...to, pose);
  const len = Math.hypot(b[0] - a[0], b[1] - a[1]) || 1;
  const [ux, uy] = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
  const head = 0.35 * len;
  const angle = Math.atan2(uy, ux);
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.moveTo(b[0] - head * Math.cos(angle - 0.5), b[1] - head * Math.sin(angle - 0.5));
  ctx.lineTo(b[0], b[1]);
  ctx.lineTo(b[0] - head * Math.cos(angle + 0.5), b[1] - head * Math.sin(angle + 0.5));
  ctx.stroke();
  if (Math.abs(ux) > Math.abs(uy)) label(text, b[0] + Math.sign(ux) * 0.4 * fontPx(), b[1], ux > 0 ? "left" : "right");
  else label(text, b[0], b[1] + Math.sign(uy) * fontPx(), "center");
}

// The person's axis: a dashed line through the centre, and arrows for where their keys send the ball.
function drawAxis(pose) {
  const h = app.maze.half_size;
  const alongY = seatInfo().screenAxis === "x"; // tilt_y rotates about y and moves the ball along x
  const onAxis = (u, v = 0) => (alongY ? [v, u] : [u, v]); // u along the axis, v across it
  const [p0, p1] = [floorPoint(...onAxis(-h), pose), floorPoint(...onAxis(h), pose)];
  ctx.save();
  ctx.strokeStyle = COLORS.axis;
  ctx.lineWidth = 2.5;
  ctx.setLineDash([10, 7]);
  ctx.beginPath();
  ctx.moveTo(p0[0], p0[1]);
  ctx.lineTo(p1[0], p1[1]);
  ctx.stroke();
  ctx.setLineDash([]);
  // The label beside the line, clear of the border wall at its end.
  const at = floorPoint(...onAxis(alongY ? 0.72 * h : 0.45 * h), pose);
  if (alongY) label("your axis", at[0] - 8, at[1], "right");
  else label("your axis", at[0], at[1] - fontPx(), "center");
  // The key arrows sit near the axis's -end, pointing across it: where those keys roll the ball.
  const texts = alongY ? ["←/A", "→/D"] : ["↓/S", "↑/W"];
  [-1, 1].forEach((dir, i) => {
    arrow(onAxis(-0.8 * h, dir * 0.1 * h), onAxis(-0.8 * h, dir * 0.26 * h), texts[i], pose);
  });
  ctx.restore();
}

function drawBall(s, pose) {
  const r = app.maze.ball_radius;
  const [x, y] = s;
  const [sx, sy, depth] = project(rotate([x, y, r], pose.a, pose.b), pose.cam);
  const R = (view.f * r) / depth;
  const g = ctx.createRadialGradient(sx - 0.35 * R, sy - 0.4 * R, 0.08 * R, sx, sy, R);
  g.addColorStop(0, "#dbe8ff");
  g.addColorStop(0.3, "#5b93ea");
  g.addColorStop(1, "#1b4a9a");
  ctx.beginPath();
  ctx.arc(sx, sy, R, 0, 2 * Math.PI);
  ctx.fillStyle = g;
  ctx.fill();
}

function drawBallShadow(s, pose) {
  const r = app.maze.ball_radius;
  fillPolygon(floorCircle(s[0] + 0.3 * r, s[1] + 0.3 * r, 0.9 * r, pose, 0.001), COLORS.shadow);
}

function depthOf(corners, pose) {
  return dot(sub(mean(corners.map((p) => rotate(p, pose.a, pose.b))), pose.cam.pos), pose.cam.fwd);
}

function sideOf([x0, y0, x1, y1], x, y) {
  return Math.sign((x1 - x0) * (y - y0) - (y1 - y0) * (x - x0));
}

// Painter's order for what stands on the floor. Border walls whose inner face the camera
// sees are behind everything inside the tray, the others in front of it; inside, the ball
// goes before the first inner wall that stands between it and the camera.
function standingOrder(s, pose) {
  const camTray = unrotate(pose.cam.pos, pose.a, pose.b);
  const h = app.maze.half_size;
  const farthestFirst = (list) => list
    .map((w) => ({ ...w, depth: depthOf(w.corners, pose) }))
    .sort((u, v) => v.depth - u.depth);
  const borders = farthestFirst(scene.borders);
  const behind = borders.filter((w) => w.inward[0] * camTray[0] + w.inward[1] * camTray[1] + h > 0);
  const before = borders.filter((w) => !behind.includes(w));
  const inside = farthestFirst(scene.inner);
  if (s) {
    const hidden = inside.findIndex((w) => sideOf(w.seg, s[0], s[1]) !== sideOf(w.seg, camTray[0], camTray[1]));
    inside.splice(hidden < 0 ? inside.length : hidden, 0, { ball: true });
  }
  return [...behind, ...inside, ...before];
}

function drawScene(s) {
  ctx.fillStyle = COLORS.background;
  ctx.fillRect(0, 0, view.width, view.height);
  if (!scene) return;
  const theta = s ? s[4] : 0;
  const phi = s ? s[5] : 0;
  const pose = { a: VISUAL_GAIN * theta, b: VISUAL_GAIN * phi, cam: camera() };
  drawBox(scene.base, COLORS.woodEdge, pose, COLORS.wood);
  drawHole(pose);
  drawAxis(pose);
  if (s) drawBallShadow(s, pose);
  for (const item of standingOrder(s, pose)) {
    if (item.ball) drawBall(s, pose);
    else drawBox(item.corners, COLORS.wall, pose, COLORS.wallTop);
  }
  // Bottom left: the top of the stage holds the phase message.
  ctx.font = `${0.85 * fontPx()}px system-ui, sans-serif`;
  ctx.textAlign = "left";
  ctx.textBaseline = "bottom";
  ctx.fillStyle = COLORS.label;
  ctx.fillText(`tilt shown x${VISUAL_GAIN}`, 10, view.height - 8);
}

// ---------------------------------------------------------------- main loop and start-up

function frame() {
  const now = performance.now();
  if ((window.devicePixelRatio || 1) !== view.dpr) resize(); // moved to another screen: no resize event
  pollGamepad();
  advanceRamp(now);
  sendIfChanged(now);
  drawScene(renderState(now));
  updateHud();
  coplay.stats.framesDrawn += 1;
  requestAnimationFrame(frame);
}

function listen() {
  window.addEventListener("keydown", onKeyDown);
  window.addEventListener("keyup", onKeyUp);
  window.addEventListener("blur", releaseAllKeys); // a key released in another window never sends keyup
  window.addEventListener("deviceorientation", onOrientation);
  window.addEventListener("keydown", unlockAudio, { capture: true });
  window.addEventListener("pointerdown", unlockAudio, { capture: true });
  el.view.addEventListener("pointerdown", onPointerDown);
  el.view.addEventListener("pointermove", onPointerMove);
  el.view.addEventListener("pointerup", onPointerUp);
  el.view.addEventListener("pointercancel", onPointerUp);
  // Buttons lose focus after a click so that Space means "ready", not "click the button again".
  const click = (button, action) => button.addEventListener("click", () => { button.blur(); action(); });
  click(el.start, ready);
  click(el.level, levelNow);
  click(el["use-tilt"], enableTilt);
  new ResizeObserver(resize).observe(el.stage);
}

function start() {
  listen();
  setupTiltButton();
  setText(el.hint, seatInfo().hint);
  resize();
  if (!sessionPart || !seatPart) {
    showFatal("Open this page at /s/{session}/{seat}");
    return;
  }
  if (!SEATS[app.seat]) console.warn(`coplay: unknown seat ${app.seat}; steering as tilt_y`);
  connect();
  setInterval(heartbeat, HEARTBEAT_CHECK_MS);
  requestAnimationFrame(frame);
}

start();
