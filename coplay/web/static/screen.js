// An online study's entry check (coplay serve --study): the server measures the round trip by pinging this page
// over a WebSocket (/p/{participant}/screen), and the person presses the two keys they will steer with. The page
// fills the form in with what it saw; the server, not this page, decides whether they go on.

const form = document.getElementById("screen-form");
const wanted = form.dataset.keys.split(",");
const seen = new Set();
const check = { measured: false };  // the module holds no state of its own but this

function mark(id, state, text) {
  document.getElementById(`check-${id}`).dataset.state = state;
  document.getElementById(id === "keys" ? "keys-seen" : id).textContent = text;
}

function update() {
  document.getElementById("continue").disabled = !(check.measured && wanted.every((k) => seen.has(k)));
}

document.getElementById("screen").value = `${screen.width}x${screen.height}`;
document.addEventListener("keydown", (e) => {
  if (!wanted.includes(e.key)) return;
  e.preventDefault();  // the arrow keys would scroll the page
  seen.add(e.key);
  document.getElementById("keys").value = [...seen].join(",");
  const all = wanted.every((k) => seen.has(k));
  mark("keys", all ? "ok" : "busy", all ? "both seen" : `${[...seen].join(" and ")} seen`);
  update();
  if (all) document.getElementById("continue").focus();
});

const scheme = location.protocol === "https:" ? "wss" : "ws";
const socket = new WebSocket(`${scheme}://${location.host}${location.pathname}/screen${location.search}`);
socket.onmessage = (e) => {
  const msg = JSON.parse(e.data);
  if (msg.type === "ping") socket.send(JSON.stringify({ type: "pong", id: msg.id, t: performance.timeOrigin + performance.now() }));
  if (msg.type === "measured") {
    check.measured = true;
    mark("connection", "ok", `${Math.round(msg.round_trip_ms)} ms round trip`);
    update();
  }
};
socket.onclose = (e) => {
  if (!check.measured) mark("connection", "bad", `could not be measured (${e.reason || "the connection closed"}): reload the page`);
};
