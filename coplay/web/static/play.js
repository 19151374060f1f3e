// coplay serve: the browser seat.
//
// Connects to /ws/{session}/{seat}, draws the tray from the server's state stream and
// sends this person's handheld tray angle about their seat's axis (the "intent").
//
// This module makes the page's objects and wires them together; each job is a module of its own:
//   net.js    the connection (reconnects, close codes), the clock offset, sending the intent
//   input.js  keyboard, pointer drag, gamepad and phone tilt -> the intent
//   scene.js  the tray, its walls and the ball, drawn from the states
//   page.js   the page's text, toasts, the countdown's display and sounds, the phase shown
// The modules hold no state of their own: it lives in the objects made here. play.html's import map
// carries the page's query (the token) to each module's URL.
//
// For tests, window.coplay = { phase, lastState, live, intent, sent, stats }:
//   phase      the last phase from the server ("waiting", "playing", ...), null before one
//   lastState  the last "state" message received, null before one
//   live       the input in use: "keyboard", "mouse", "touch", "gamepad", "tilt", or null
//   intent     the current intent (rad), what the next intent message carries
//   sent       how many intent messages were sent
//   stats      { framesDrawn, states }: animation frames drawn, state messages received

import { Clock, Connection, IntentSender, pageMs, socketUrl } from "./net.js";
import { NEXT_STEP } from "./codes.js";
import { SEATS, createInput } from "./input.js";
import { createScene } from "./scene.js";
import { createPage, findElements } from "./page.js";

function main() {
  const coplay = { phase: null, lastState: null, live: null, intent: 0, sent: 0, stats: { framesDrawn: 0, states: 0 } };
  window.coplay = coplay;

  // The page is ROOT/s/{session}/{seat}: ROOT is where a proxy serves the app ("" when none does).
  const [sessionPart, seatPart] = location.pathname.split("/").slice(-2);
  const el = findElements(document);
  // What the server said of this session and seat.
  const session = {
    seat: seatPart ? decodeURIComponent(seatPart) : "tilt_y",
    maze: null,
    // The welcome's: how intents are made and how often they may be sent. Until it comes the page holds level.
    input: { max_intent: 0, hand_rate: 0, max_messages_per_s: 1, heartbeat_s: 1 },
    countdown: null,  // the welcome's: the beeps before a trial
    trials: null,
    phaseTrial: null,
    readySent: false,
    stopped: false,
  };
  const seatInfo = () => SEATS[session.seat] ?? SEATS.tilt_y;
  const limits = () => session.input;

  const page = createPage(el, coplay);
  const clock = new Clock();
  const scene = createScene({ canvas: el.view, stage: el.stage, seat: seatInfo, clock });
  // An online study's next step, from the page the server wrote (empty outside a study).
  const nextStep = document.querySelector('meta[name="coplay-next"]')?.content ?? "";
  const connection = new Connection(socketUrl(location, sessionPart, seatPart), {
    handlers: {
      welcome: onWelcome,
      state: onState,
      phase: onPhase,
      cue: onCue,
      status: (msg) => page.showStatus(msg.line ?? ""),
      ping: (msg) => connection.send({ type: "pong", id: msg.id, t: pageMs() }),
      error: onError,
    },
    onLost() {
      page.hideStart(); // a ready could not be sent; the next welcome and phase bring it back
      page.showConnection("connection lost: reconnecting");
    },
    onFinal(reason, code) {
      page.hideStart();
      session.stopped = true;
      // In an online study the server closes with NEXT_STEP when this part is over; the page goes on to the study's
      // next step (the address the server wrote into the page: never one a message could name).
      if (code === NEXT_STEP && nextStep) {
        page.showFatal("On to the next part…");
        location.assign(nextStep);
        return;
      }
      page.showFatal(reason);
    },
  });
  // Page Visibility: the server counts the time a study's participant spends away from a trial.
  const sayVisibility = () => connection.send({ type: "visibility", hidden: document.hidden, t: pageMs() });
  document.addEventListener("visibilitychange", sayVisibility);
  const sender = new IntentSender({ connection, hook: coplay, limits, toast: page.toast });
  const input = createInput({
    hook: coplay,
    limits,
    seat: seatInfo,
    canvas: el.view,
    size: scene.size,
    ready,
    sendForEvent: (e) => sender.afterEvent(e),
    toast: page.toast,
  });

  function onWelcome(msg) {
    connection.markWelcomed();
    session.seat = msg.seat ?? session.seat;
    session.maze = msg.maze;
    session.input = msg.input;
    session.countdown = msg.countdown;
    session.trials = msg.trials;
    clock.reset();  // a new connection may be a new server: its clock and states start afresh
    scene.welcome(msg.maze);
    page.showConnection(null);
    page.showSeat(seatInfo().hint, msg);
    sender.send(pageMs());  // the server learns the current angle at once
    if (document.hidden) sayVisibility();
  }

  function onState(msg) {
    coplay.stats.states += 1;
    coplay.lastState = msg;
    clock.observe(msg.t);
    scene.addState(msg);
  }

  function onPhase(msg) {
    coplay.phase = msg.phase;
    session.phaseTrial = msg.trial;
    if (msg.trials !== undefined) session.trials = msg.trials;
    session.readySent = false;
    if (msg.phase !== "countdown") page.clearCount();
    if (!session.stopped) page.showPhase(msg.phase, msg.message ?? "", canReady());
  }

  function onCue(msg) {
    if (msg.kind === "countdown" && session.countdown) page.playCountdown(session.countdown);
    else if (msg.kind === "end") page.beep(660, 0.3, 0);
  }

  function onError(msg) {
    console.error("coplay: server error", msg.error, msg.detail);
    page.toast(`Server: ${msg.error}${msg.detail ? ` (${msg.detail})` : ""}`);
  }

  function canReady() {
    return (coplay.phase === "waiting" || coplay.phase === "rest") && !session.readySent && !session.stopped;
  }

  function ready() {
    page.unlockAudio(); // for the gamepad button; keys and taps unlock in their own listeners
    if (!canReady() || !connection.send({ type: "ready" })) return;
    session.readySent = true;
    page.hideStart();
  }

  function frame() {
    const now = performance.now();
    scene.resizeIfMoved();
    input.pollGamepad();
    input.advanceRamp(now);
    sender.ifChanged(now);
    scene.draw(now);
    page.updateHud(session, input.tiltZero());
    coplay.stats.framesDrawn += 1;
    requestAnimationFrame(frame);
  }

  function listen() {
    window.addEventListener("keydown", input.onKeyDown);
    window.addEventListener("keyup", input.onKeyUp);
    window.addEventListener("blur", input.releaseAllKeys); // a key released in another window never sends keyup
    window.addEventListener("deviceorientation", input.onOrientation);
    window.addEventListener("keydown", page.unlockAudio, { capture: true });
    window.addEventListener("pointerdown", page.unlockAudio, { capture: true });
    el.view.addEventListener("pointerdown", input.onPointerDown);
    el.view.addEventListener("pointermove", input.onPointerMove);
    el.view.addEventListener("pointerup", input.onPointerUp);
    el.view.addEventListener("pointercancel", input.onPointerUp);
    // Buttons lose focus after a click so that Space means "ready", not "click the button again".
    const click = (button, action) => button.addEventListener("click", () => { button.blur(); action(); });
    click(el.start, ready);
    click(el.level, input.levelNow);
    click(el["use-tilt"], input.enableTilt);
    new ResizeObserver(scene.resize).observe(el.stage);
  }

  listen();
  input.setupTiltButton(el["use-tilt"]);
  page.showHint(seatInfo().hint);
  scene.resize();
  if (!sessionPart || !seatPart) {
    page.showFatal("Open this page at /s/{session}/{seat}");
    return;
  }
  if (!SEATS[session.seat]) console.warn(`coplay: unknown seat ${session.seat}; steering as tilt_y`);
  connection.connect();
  sender.startHeartbeat();
  requestAnimationFrame(frame);
}

main();
