// coplay serve's page: the person's inputs -> the intent.
//
// Keyboard, a pointer drag (mouse, finger, pen), a gamepad stick and the phone's tilt each set
// hook.intent (rad) and hook.live (the input in use). createInput() holds their state; the page
// wires its handlers to the window's and the canvas's events.

const DEADZONE = 0.08;
const DRAG_FULL_SCALE = 0.3;    // a drag of 30% of the canvas's smaller side gives max_intent
const TILT_TAKEOVER_RAD = 0.01; // a tilt this far from where it was when another input took over
const DEG = 180 / Math.PI;

// Per seat: key -> direction, the screen axis of a drag and the stick axis (both positive
// right/down, like the keys), and the DeviceOrientation angle that is the handheld angle.
export const SEATS = Object.freeze({
  tilt_y: Object.freeze({
    keys: Object.freeze({ ArrowRight: 1, d: 1, ArrowLeft: -1, a: -1 }),
    screenAxis: "x", padAxis: 0, tiltAngle: "gamma",
    hint: "You tilt the tray left–right: ←/→ or A/D, drag sideways, gamepad stick, or phone tilt.",
  }),
  tilt_x: Object.freeze({
    keys: Object.freeze({ ArrowDown: 1, s: 1, ArrowUp: -1, w: -1 }),
    screenAxis: "y", padAxis: 1, tiltAngle: "beta",
    hint: "You tilt the tray up–down: ↑/↓ or W/S, drag up or down, gamepad stick, or phone tilt.",
  }),
});

function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }

function normalKey(e) {
  return e.key.length === 1 ? e.key.toLowerCase() : e.key;
}

function pointerDevice(e) {
  return e.pointerType === "mouse" ? "mouse" : "touch"; // a pen drags like a finger
}

function firstGamepad() {
  const pads = navigator.getGamepads?.() ?? [];
  return Array.from(pads).find((p) => p && p.connected) ?? null;
}

// hook: the window.coplay object (intent, live); limits(): the welcome's input limits (max_intent, hand_rate);
// seat(): this seat's SEATS entry; canvas: where drags start; size(): the canvas's CSS size {width, height};
// ready(): the person asks for the next trial; sendForEvent(e): an input event changed the intent;
// toast(text): tells the person something.
export function createInput({ hook, limits, seat, canvas, size, ready, sendForEvent, toast }) {
  const keys = new Map();  // held key -> direction
  const ramp = { at: performance.now() };
  const drag = { id: null, start: 0, last: 0 };
  const pad = { active: false, buttonDown: false };
  const tilt = { raw: null, zero: 0, ref: 0, wanted: false };

  const clampIntent = (v) => clamp(v, -limits().max_intent, limits().max_intent);

  // Makes `device` the live input. Tilt must then move TILT_TAKEOVER_RAD from here to win back.
  function use(device) {
    hook.live = device;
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
    if (hook.live === "keyboard") target = keyDirection() * limits().max_intent;
    else if ((hook.live === "mouse" || hook.live === "touch") && drag.id === null) target = 0;
    if (target === null) return;
    const step = limits().hand_rate * dt;
    hook.intent = clampIntent(hook.intent + clamp(target - hook.intent, -step, step));
  }

  function onKeyDown(e) {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const key = normalKey(e);
    const dir = seat().keys[key];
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
    return seat().screenAxis === "x" ? e.clientX : e.clientY;
  }

  function onPointerDown(e) {
    if (drag.id !== null || (e.pointerType === "mouse" && e.button !== 0)) return;
    e.preventDefault();
    canvas.setPointerCapture(e.pointerId);
    drag.id = e.pointerId;
    drag.start = drag.last = dragPosition(e);
    hook.intent = 0;
    use(pointerDevice(e));
    sendForEvent(e);
  }

  function onPointerMove(e) {
    if (e.pointerId !== drag.id) return;
    const { width, height } = size();
    const fullScale = DRAG_FULL_SCALE * Math.min(width, height);
    drag.last = dragPosition(e);
    const moved = (drag.last - drag.start) / fullScale;
    hook.intent = clampIntent(moved * limits().max_intent);
    use(pointerDevice(e));
    sendForEvent(e);
  }

  function onPointerUp(e) {
    if (e.pointerId !== drag.id) return;
    drag.id = null;
    ramp.at = e.timeStamp; // the return to level starts at the release
    sendForEvent(e);
  }

  function pollGamepad() {
    const gp = firstGamepad();
    pad.active = false; // a pad unplugged mid-push must not keep holding the input
    if (!gp) return;
    const value = gp.axes[seat().padAxis] ?? 0;
    pad.active = Math.abs(value) > DEADZONE;
    if (pad.active) use("gamepad");
    if (hook.live === "gamepad") hook.intent = clampIntent(pad.active ? value * limits().max_intent : 0);
    const pressed = Boolean(gp.buttons[0]?.pressed);
    if (pressed && !pad.buttonDown) ready();
    pad.buttonDown = pressed;
  }

  function otherInputHeld() {
    return keys.size > 0 || drag.id !== null || pad.active;
  }

  function onOrientation(e) {
    if (e.beta == null || e.gamma == null) return;
    tilt.raw = e[seat().tiltAngle] / DEG;
    if (tilt.wanted) {
      tilt.wanted = false;
      tilt.zero = tilt.raw;
      use("tilt");
    } else if (hook.live !== "tilt" && !otherInputHeld() && Math.abs(tilt.raw - tilt.ref) > TILT_TAKEOVER_RAD) {
      use("tilt");
    }
    if (hook.live !== "tilt") return;
    hook.intent = clampIntent(tilt.raw - tilt.zero);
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

  function setupTiltButton(button) {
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
    if (hook.live === "tilt" && tilt.raw !== null) {
      tilt.zero = tilt.raw;
    } else if (drag.id !== null) {
      drag.start = drag.last; // the drag goes on from level
    }
    hook.intent = 0;
  }

  return {
    onKeyDown,
    onKeyUp,
    releaseAllKeys,
    onPointerDown,
    onPointerMove,
    onPointerUp,
    onOrientation,
    pollGamepad,
    advanceRamp,
    levelNow,
    enableTilt,
    setupTiltButton,
    tiltZero: () => tilt.zero,  // the pose that tilt takes as level (rad)
  };
}
