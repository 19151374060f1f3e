// coplay serve's page: the tray, its walls and the ball, drawn on a canvas from the server's states.
//
// createScene() keeps the recent states and draws, each animation frame, the state of RENDER_DELAY_S ago on
// the server's clock, blended between the two states around it, through a fixed perspective camera.

const VISUAL_GAIN = 3;          // 0.1 rad is hard to see: tilts are drawn three times larger
const RENDER_DELAY_S = 0.06;    // draw 3 states (at 50 Hz) behind the server so one lies on each side
const MAX_LERP_GAP_S = 0.25;    // states further apart (a pause between trials) are not blended
const CAMERA_PITCH = 55 * Math.PI / 180;
const LIGHT = normalize([-0.35, -0.45, 0.82]); // from the front left, above (world frame)

const COLORS = Object.freeze({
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
});

// ---------------------------------------------------------------- small maths and the geometry

function clamp(v, lo, hi) { return Math.min(hi, Math.max(lo, v)); }
function normalize(v) { const n = Math.hypot(...v) || 1; return v.map((c) => c / n); }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function mean(points) { return [0, 1, 2].map((i) => points.reduce((s, p) => s + p[i], 0) / points.length); }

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

function shade(rgb, normal) {
  const light = 0.62 + 0.38 * Math.max(0, dot(normal, LIGHT));
  return `rgb(${rgb.map((c) => Math.round(c * light)).join(",")})`;
}

const BOX_FACES = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]];

function depthOf(corners, pose) {
  return dot(sub(mean(corners.map((p) => rotate(p, pose.a, pose.b))), pose.cam.pos), pose.cam.fwd);
}

function sideOf([x0, y0, x1, y1], x, y) {
  return Math.sign((x1 - x0) * (y - y0) - (y1 - y0) * (x - x0));
}

// ---------------------------------------------------------------- the scene

// canvas: what it draws on; stage: the element whose size the canvas takes; seat(): this seat's SEATS entry
// (its screenAxis); clock: the server's time (a net.js Clock).
export function createScene({ canvas, stage, seat, clock }) {
  const ctx = canvas.getContext("2d");
  const states = [];  // recent state messages, oldest first
  const view = { width: 0, height: 0, dpr: 1, f: 1, cx: 0, cy: 0 };
  let maze = null;      // the welcome's
  let geometry = null;  // the boxes built from it

  // The state at (server now - RENDER_DELAY_S), blended between the two states around it.
  function renderState(nowMs) {
    if (!states.length) return null;
    const t = clock.serverNow(nowMs) - RENDER_DELAY_S;
    let i = states.length - 1;
    while (i > 0 && states[i].t > t) i -= 1;
    const a = states[i];
    const b = states[i + 1];
    if (!b || t <= a.t) return a.s;
    if (b.t - a.t > MAX_LERP_GAP_S || b.trial !== a.trial) return a.s;
    const w = (t - a.t) / (b.t - a.t);
    return a.s.map((v, k) => v + (b.s[k] - v) * w);
  }

  function camera() {
    const dist = 5 * (maze?.half_size ?? 0.25); // far enough for a gentle perspective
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
    if (!geometry) return;
    const m = VISUAL_GAIN * maze.max_angle;
    const cam = camera();
    Object.assign(view, { f: 1, cx: 0, cy: 0 });
    const xs = [];
    const ys = [];
    for (const a of [-m, 0, m]) {
      for (const b of [-m, 0, m]) {
        for (const p of [...geometry.base, ...geometry.borders[0].corners, ...geometry.borders[1].corners]) {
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
    const rect = stage.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    view.dpr = dpr;
    view.width = rect.width;
    view.height = rect.height;
    canvas.width = Math.round(rect.width * dpr);
    canvas.height = Math.round(rect.height * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    fitView();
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
    const [gx, gy] = maze.goal;
    const pts = floorCircle(gx, gy, maze.goal_radius, pose);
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
    const h = maze.half_size;
    const alongY = seat().screenAxis === "x"; // tilt_y rotates about y and moves the ball along x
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
    const r = maze.ball_radius;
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
    const r = maze.ball_radius;
    fillPolygon(floorCircle(s[0] + 0.3 * r, s[1] + 0.3 * r, 0.9 * r, pose, 0.001), COLORS.shadow);
  }

  // Painter's order for what stands on the floor. Border walls whose inner face the camera
  // sees are behind everything inside the tray, the others in front of it; inside, the ball
  // goes before the first inner wall that stands between it and the camera.
  function standingOrder(s, pose) {
    const camTray = unrotate(pose.cam.pos, pose.a, pose.b);
    const h = maze.half_size;
    const farthestFirst = (list) => list
      .map((w) => ({ ...w, depth: depthOf(w.corners, pose) }))
      .sort((u, v) => v.depth - u.depth);
    const borders = farthestFirst(geometry.borders);
    const behind = borders.filter((w) => w.inward[0] * camTray[0] + w.inward[1] * camTray[1] + h > 0);
    const before = borders.filter((w) => !behind.includes(w));
    const inside = farthestFirst(geometry.inner);
    if (s) {
      const hidden = inside.findIndex((w) => sideOf(w.seg, s[0], s[1]) !== sideOf(w.seg, camTray[0], camTray[1]));
      inside.splice(hidden < 0 ? inside.length : hidden, 0, { ball: true });
    }
    return [...behind, ...inside, ...before];
  }

  function drawScene(s) {
    ctx.fillStyle = COLORS.background;
    ctx.fillRect(0, 0, view.width, view.height);
    if (!geometry) return;
    const theta = s ? s[4] : 0;
    const phi = s ? s[5] : 0;
    const pose = { a: VISUAL_GAIN * theta, b: VISUAL_GAIN * phi, cam: camera() };
    drawBox(geometry.base, COLORS.woodEdge, pose, COLORS.wood);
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

  return {
    // A welcome: its maze, and the states start afresh (a new connection may be a new server).
    welcome(newMaze) {
      states.length = 0;
      maze = newMaze;
      geometry = buildScene(newMaze);
      fitView();
    },
    addState(msg) {
      states.push(msg);
      while (states.length > 2 && states[1].t < msg.t - 1) states.shift();
    },
    resize,
    // Moved to another screen: no resize event comes.
    resizeIfMoved() {
      if ((window.devicePixelRatio || 1) !== view.dpr) resize();
    },
    draw(nowMs) {
      drawScene(renderState(nowMs));
    },
    size: () => ({ width: view.width, height: view.height }),  // the canvas's CSS size (px)
  };
}
