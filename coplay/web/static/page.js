// coplay serve's page: its text, the toasts, the countdown's display and the sounds, the phase shown.
//
// findElements() gathers the page's elements by id; createPage() keeps the toast's and the countdown's
// timers and the audio context, and writes the page's text.

const ELEMENT_IDS = Object.freeze(["trial", "clock", "score", "stage", "view", "conn", "overlay", "message", "count",
  "start", "toast", "status", "input-line", "level", "use-tilt", "hint"]);
const TOAST_MS = 4000;
const DEG = 180 / Math.PI;

// id -> element, for every element the page's modules use.
export function findElements(doc) {
  const el = {};
  for (const id of ELEMENT_IDS) el[id] = doc.getElementById(id);
  return el;
}

export function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

function signedDeg(rad) { return `${rad >= 0 ? "+" : "−"}${Math.abs(rad * DEG).toFixed(1)}°`; }

// el: findElements()'s; hook: the window.coplay object (phase, lastState, live, intent), read for the bar.
export function createPage(el, hook) {
  const audio = { ctx: null };
  let toastTimer = 0;
  let countTimers = [];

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

  // canReady: whether the Start button is offered.
  function showPhase(phase, message, canReady) {
    setText(el.message, message);
    el.overlay.classList.toggle("playing", phase === "playing");
    el.start.hidden = !canReady;
  }

  function showSeat(hint, welcome) {
    const partner = welcome.partner ? ` Partner: ${welcome.partner}.` : "";
    setText(el.hint, `${hint}${partner}`);
  }

  function toast(text) {
    setText(el.toast, text);
    el.toast.hidden = false;
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => { el.toast.hidden = true; }, TOAST_MS);
  }

  // The bar and the input panel, refreshed each frame (setText skips unchanged text).
  // session: { phaseTrial, trials, maze }; tiltZero: the pose tilt takes as level (rad).
  function updateHud({ phaseTrial, trials, maze }, tiltZero) {
    const trial = phaseTrial ?? hook.lastState?.trial;
    const of = trials ? ` of ${trials}` : "";
    setText(el.trial, trial == null ? "" : `Trial ${Math.min(trial + 1, trials ?? Infinity)}${of}`);
    const s = hook.lastState;
    const playing = hook.phase === "playing" && s && maze;
    const framesLeft = playing ? Math.max(0, maze.max_frames - s.frame) : 0;
    setText(el.clock, playing ? `${(framesLeft * maze.frame_duration).toFixed(1)} s` : "");
    setText(el.score, playing ? `score ${framesLeft}` : "");
    const zero = hook.live === "tilt" ? tiltZero : 0;
    const live = hook.live ? `input: ${hook.live} · zero ${signedDeg(zero)} · intent ${signedDeg(hook.intent)}` : "input: none yet";
    setText(el["input-line"], live);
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

  // The beeps, with the count shown as well for whoever cannot hear them (the welcome's countdown).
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

  return {
    showConnection,
    showFatal,
    showPhase,
    showSeat,
    showHint: (text) => setText(el.hint, text),
    showStatus: (line) => setText(el.status, line),
    hideStart: () => { el.start.hidden = true; },
    toast,
    updateHud,
    unlockAudio,
    beep,
    playCountdown,
    clearCount,
  };
}
