// coplay serve's page: the connection to the server.
//
//   Connection    the WebSocket to /ws/{session}/{seat}: reconnects with backoff, except after the close codes
//                 after which reconnecting cannot help; hands each message to the handler for its type
//   Clock         the offset between the page's clock and the server's, from the states' times
//   IntentSender  the intent messages: at once after an input event, then at most at the welcome's rate
//                 when the angle changes, and at least once a heartbeat
//
// Nothing here touches the page's DOM: what the page shows goes through the callbacks it is given.

// The close codes after which reconnecting cannot help, each with what to say when the server gives no reason:
// a module the server builds from coplay.web.messages.CloseCode (the page holds no copy of them).
import { FINAL_CLOSES } from "./codes.js";

const OFFSET_WINDOW = 150;      // the clock offset is the minimum over the last 3 s of states
const BACKOFF_MS = Object.freeze({ first: 500, max: 5000 });
const EVENT_SEND_GAP_MS = 10;   // an input event is sent at once if the last message is older than this
const RATE_HEADROOM = 0.8;      // intents use 80% of max_messages_per_s, leaving room for pongs and readies
const HEARTBEAT_CHECK_MS = 20;

// The page's time (ms since the epoch) of a performance.now() reading.
export function pageMs(perfMs = performance.now()) {
  return performance.timeOrigin + perfMs;
}

// The channel's URL for this page's session and seat, with the page's query (the token) on it. The page is
// ROOT/s/{session}/{seat}; the channel is ROOT/ws/{session}/{seat} (ROOT: where a proxy serves the app, or "").
export function socketUrl(location, sessionPart, seatPart) {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const root = location.pathname.split("/").slice(0, -3).join("/");
  return `${scheme}://${location.host}${root}/ws/${sessionPart}/${seatPart}${location.search}`;
}

// handlers: message type -> function(msg). onLost(): the socket closed and a reconnect is coming.
// onFinal(text, code): it closed for good, with the reason to show and the close code.
export class Connection {
  #url;
  #handlers;
  #onLost;
  #onFinal;
  #ws = null;
  #welcomed = false;
  #retries = 0;

  constructor(url, { handlers, onLost, onFinal }) {
    this.#url = url;
    this.#handlers = handlers;
    this.#onLost = onLost;
    this.#onFinal = onFinal;
  }

  // Whether this socket's welcome has come (intents wait for it).
  get welcomed() {
    return this.#welcomed;
  }

  connect() {
    const ws = new WebSocket(this.#url);
    this.#ws = ws;
    ws.onmessage = (e) => this.#receive(e.data);
    ws.onclose = (e) => this.#closed(e);
  }

  // The welcome came: intents may go, and the next loss backs off from the start again.
  markWelcomed() {
    this.#welcomed = true;
    this.#retries = 0;
  }

  send(msg) {
    const ws = this.#ws;
    if (!ws || ws.readyState !== WebSocket.OPEN) return false;
    ws.send(JSON.stringify(msg));
    return true;
  }

  #receive(text) {
    let msg;
    try {
      msg = JSON.parse(text);
    } catch {
      console.warn("coplay: a message that is not JSON", text);
      return;
    }
    const handler = this.#handlers[msg.type];
    if (handler) handler(msg);
    else console.warn("coplay: unknown message type", msg.type);
  }

  #closed(e) {
    this.#ws = null;
    this.#welcomed = false;
    const final = FINAL_CLOSES.get(e.code);
    if (final !== undefined) {
      this.#onFinal(e.reason || final, e.code);
      return;
    }
    this.#onLost();
    const delay = Math.min(BACKOFF_MS.max, BACKOFF_MS.first * 2 ** this.#retries);
    this.#retries += 1;
    setTimeout(() => this.connect(), delay);
  }
}

// (page receive time - server t) over the recent states; the smallest is the offset.
export class Clock {
  #offsets = [];

  observe(serverT) {
    this.#offsets.push(pageMs() / 1000 - serverT);
    if (this.#offsets.length > OFFSET_WINDOW) this.#offsets.shift();
  }

  // A new connection may be a new server: its clock starts afresh.
  reset() {
    this.#offsets.length = 0;
  }

  // The server's time (s) at the performance.now() reading nowMs.
  serverNow(nowMs) {
    const offset = this.#offsets.length ? Math.min(...this.#offsets) : 0;
    return pageMs(nowMs) / 1000 - offset;
  }
}

// hook: the window.coplay object (its intent, live and sent); limits(): the welcome's input limits;
// toast(text): tells the person something went wrong.
export class IntentSender {
  #connection;
  #hook;
  #limits;
  #toast;
  #at = -Infinity;  // performance.now() of the last intent sent
  #angle = NaN;     // and its angle

  constructor({ connection, hook, limits, toast }) {
    this.#connection = connection;
    this.#hook = hook;
    this.#limits = limits;
    this.#toast = toast;
  }

  #minGapMs() {
    return 1000 / (this.#limits().max_messages_per_s * RATE_HEADROOM);
  }

  // The current intent, stamped tMs (page time), if the welcome has come.
  send(tMs) {
    if (!this.#connection.welcomed) return;
    const hook = this.#hook;
    let angle = hook.intent;
    if (!Number.isFinite(angle)) {
      console.warn("coplay: the intent was not a number; sending level (0)");
      this.#toast("Input gave no valid angle: sent level (0)");
      angle = hook.intent = 0;
    }
    const max = this.#limits().max_intent;
    angle = Math.min(max, Math.max(-max, angle));
    if (!this.#connection.send({ type: "intent", angle, t: tMs, device: hook.live ?? "keyboard" })) return;
    hook.sent += 1;
    this.#at = performance.now();
    this.#angle = angle;
  }

  // After an input event: send now unless a message went out very recently (the frame loop follows up).
  afterEvent(e) {
    if (performance.now() - this.#at > Math.max(EVENT_SEND_GAP_MS, this.#minGapMs())) this.send(pageMs(e.timeStamp));
  }

  // Once per animation frame: send if the angle changed (NaN counts as a change).
  ifChanged(nowMs) {
    const changed = !(Math.abs(this.#hook.intent - this.#angle) <= 1e-6);
    if (changed && nowMs - this.#at >= this.#minGapMs()) this.send(pageMs(nowMs));
  }

  heartbeat() {
    const now = performance.now();
    if (now - this.#at >= this.#limits().heartbeat_s * 1000) this.send(pageMs(now));
  }

  startHeartbeat() {
    setInterval(() => this.heartbeat(), HEARTBEAT_CHECK_MS);
  }
}
