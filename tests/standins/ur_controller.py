"""A UR controller stand-in for the tests: Dashboard (29999), script (30003) and RTDE (30004) on loopback.

It speaks enough of the protocols for the real ``ur_rtde`` 1.6.5 ``RTDEControlInterface`` and
``RTDEReceiveInterface`` to connect, upload their control script and drive a simulated TCP. It runs in its own
process (the bindings' constructor holds the GIL, so a server thread in the test process would deadlock)::

    with URControllerStandIn(host=None) as ur:  # a free 127/8 address; the ports accept when this returns
        robot = URRobot(ur.host, mount)         # the real client, as in the lab
        ...
        ur.protective_stop()                    # side channel: what a person or the safety system would do
        ur.state()["pose"], ur.commands()       # what the "robot" did and which commands it received

``python -m tests.standins.ur_controller`` serves on 127.0.0.1 until Ctrl-C, to try a client by hand.

What it models, after ur_rtde's control script: ``output_int_register_0`` is the script's handshake (1 ready,
2 done until the client clears ``input_int_register_0``); real-time commands (speedL) and watchdog kicks do not
wait; ``speedL`` holds its target until a new command, a stop or the watchdog; ``setWatchdog`` arms a watchdog fed
by every input packet whose trip stops the program (the script's "stop" action); a protective stop pauses the
program, an emergency stop stops it and cuts power; neither clears itself (only Dashboard ``unlock protective
stop`` clears a protective stop).

Plant hook: ``URControllerStandIn(plant_factory=...)`` takes a picklable callable that is called once in the
server process and returns ``plant(dt, tcp_speed) -> tcp_pose``. The server calls it once with ``dt=0`` for the
initial pose, then every tick (about 2 ms, under its lock) with the acceleration-limited TCP speed
([vx, vy, vz, wx, wy, wz], base frame), and reports the returned pose [x, y, z, rx, ry, rz] as actual_TCP_pose.
The default is ``IntegratingPlant``; a twin mode can pass a factory (e.g. ``functools.partial`` of a module-level
function) that builds a MuJoCo tray in that process and steps it.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import re
import signal
import socket
import struct
import threading
import time
from collections.abc import Callable

import numpy as np

from tests.standins import STANDIN_NICE

HOST = "127.0.0.1"
DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT = 29999, 30003, 30004
# A CB3 (the paper's UR10) by default: ur_rtde then streams at 125 Hz and asks the Dashboard nothing. From major
# version 5 (e-Series) it streams at 500 Hz and asks PolyscopeVersion, and from 5.6 the serial number.
CB3, E_SERIES = (3, 15, 7, 106331), (5, 11, 1, 108318)
SERIAL_NUMBER = "20175500001"
TICK_S = 0.002  # the plant's step
STOP_DECELERATION = 10.0  # what the controller uses for a program stop (watchdog, stopScript)

# ur_rtde's command numbers (written to input_int_register_0); its script runs the real-time ones without the
# ready/done handshake. A watchdog kick is no command: input recipe 11 writing 0 (any input packet feeds it).
COMMANDS = {
    1: "moveJ", 3: "moveL", 6: "forceMode", 9: "speedJ", 10: "speedL", 11: "servoJ", 15: "speedStop",
    16: "servoStop", 24: "servoL", 31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ", 35: "setWatchdog",
    36: "isPoseWithinSafetyLimits", 255: "stopScript",
}  # fmt: skip
REALTIME_COMMANDS = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
KICK_RECIPE = 11

# RTDE message types, and the struct code of each RTDE data type.
PROTOCOL_VERSION, URCONTROL_VERSION, TEXT, DATA, SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE = map(ord, "VvMUOISP")
FORMATS = {
    "BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}  # fmt: skip
# The RTDE variables of the UR guide, by type (outputs and inputs; registers are matched by pattern below).
_VARIABLES = {
    "DOUBLE": "timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
    "actual_robot_voltage actual_robot_current standard_analog_input0 standard_analog_input1 "
    "standard_analog_output0 standard_analog_output1 io_current euromap67_24V_voltage euromap67_24V_current "
    "tool_analog_input0 tool_analog_input1 tool_output_current tool_temperature tcp_force_scalar payload "
    "joint_position_deviation_ratio collision_detection_ratio speed_slider_fraction standard_analog_output_0 "
    "standard_analog_output_1 speed_scaling_combined",
    "VECTOR6D": "target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_current "
    "joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed "
    "joint_temperatures actual_joint_voltage ft_raw_wrench payload_inertia actual_current_window "
    "actual_current_as_torque external_force_torque",
    "VECTOR3D": "actual_tool_accelerometer elbow_position elbow_velocity payload_cog",
    "VECTOR6INT32": "joint_mode",
    "UINT64": "actual_digital_input_bits actual_digital_output_bits",
    "INT32": "robot_mode safety_mode safety_status tool_output_voltage time_scale_source",
    "UINT32": "runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits "
    "euromap67_output_bits tool_mode tool_analog_input_types script_control_line output_bit_registers0_to_31 "
    "output_bit_registers32_to_63 input_bit_registers0_to_31 input_bit_registers32_to_63 speed_slider_mask",
    "UINT8": "standard_digital_output_mask standard_digital_output configurable_digital_output_mask "
    "configurable_digital_output tool_digital_output_mask tool_digital_output standard_analog_output_mask "
    "standard_analog_output_type tool_output_mode tool_digital_output0_mode tool_digital_output1_mode",
}
VARIABLE_TYPES = {name: kind for kind, names in _VARIABLES.items() for name in names.split()}
_REGISTER = re.compile(r"(?:input|output)_(int|double|bit)_register_(\d+)$")


def variable_type(name: str) -> str | None:
    """The RTDE type of a variable name, or None where a controller would answer NOT_FOUND."""
    if name in VARIABLE_TYPES:
        return VARIABLE_TYPES[name]
    m = _REGISTER.match(name)
    if m and int(m.group(2)) < (128 if m.group(1) == "bit" else 48):
        return {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}[m.group(1)]
    return None


def _zero(kind: str):
    n = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}.get(kind)
    scalar = False if kind == "BOOL" else 0.0 if kind in ("DOUBLE", "VECTOR3D", "VECTOR6D") else 0
    return [scalar] * n if n else scalar


# Rotation vectors (UR poses carry orientation as axis * angle). The stand-in's own, not coplay's: importing any of
# coplay loads the whole package (MuJoCo, gymnasium), most of a stand-in's start, and a controller that shared
# coplay's rotation maths could not catch a mistake in it.
def rotation_vector_matrix(vector) -> np.ndarray:
    """The rotation matrix of a rotation vector (Rodrigues' formula)."""
    v = np.asarray(vector, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def matrix_to_rotvec(R) -> np.ndarray:
    R = np.asarray(R, float)
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    if angle > np.pi - 1e-4:  # near pi the skew part vanishes: take the axis from R + I
        B = (R + np.eye(3)) / 2
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / np.sqrt(B[i, i])
        return axis * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2 * np.sin(angle)) * angle


DEFAULT_POSE = (0.255, 0.2, 0.6, 0.0, 0.0, 0.0)  # where the paper's UR10 holds the tray (m), level


class IntegratingPlant:
    """The default plant: the TCP moves exactly at the speed it is given (speedL semantics, base frame)."""

    def __init__(self, initial_pose=DEFAULT_POSE):
        self.position = np.array(initial_pose[:3], float)
        self.rotation = rotation_vector_matrix(initial_pose[3:])

    def __call__(self, dt: float, tcp_speed: np.ndarray) -> np.ndarray:
        self.position = self.position + tcp_speed[:3] * dt
        self.rotation = rotation_vector_matrix(tcp_speed[3:] * dt) @ self.rotation  # angular velocity in the base frame
        return np.concatenate([self.position, matrix_to_rotvec(self.rotation)])


# ----------------------------------------------------------------------------------------------------------------
# The server side (runs in the stand-in's process).


class _Controller:
    """The robot, its safety system and the control script's register handshake; every method holds the lock."""

    def __init__(self, plant: Callable[[float, np.ndarray], np.ndarray], version: tuple[int, int, int, int]):
        self.version = version
        self.lock = threading.Lock()
        self._fresh(plant)

    def reset(self, plant: Callable[[float, np.ndarray], np.ndarray]) -> None:
        """As if the controller had just been started with this plant: for a test that reuses the process."""
        with self.lock:
            self._fresh(plant)

    def _fresh(self, plant: Callable[[float, np.ndarray], np.ndarray]) -> None:
        self.t0 = time.monotonic()
        self.time = 0.0  # controller time of the current pose (its last tick)
        self.plant = plant
        self.pose = np.asarray(plant(0.0, np.zeros(6)), float)
        self.speed = np.zeros(6)
        self.target = np.zeros(6)
        self.acceleration = 0.25
        self.program_running = False
        self.script_state = 0  # output_int_register_0: 1 ready, 2 done
        self.answer = 0  # output_int_register_1: a query's answer (isPoseWithinSafetyLimits: 1 within)
        self.pose_safe = True  # what the safety system says of any pose; the side channel "pose_unsafe" changes it
        self.executing = False  # the script's flag: a non-real-time command ran and waits for the client's clear
        self.safety = "normal"  # or "protective_stop" / "emergency_stop"
        self.watchdog_s: float | None = None
        self.last_input = time.monotonic()
        self.inputs: dict[str, object] = {"input_int_register_0": 0}
        self.script = ""
        self.log: list[dict] = []

    def _log(self, event: str, **fields) -> None:
        self.log.append({"t": round(time.monotonic() - self.t0, 4), "event": event, **fields})

    # ---- what the clients and the side channel do
    def script_arrived(self, text: str) -> None:
        with self.lock:
            self.script = text
            self._log("script", chars=len(text))
            if self.safety == "normal":
                self.program_running, self.watchdog_s, self.executing, self.script_state = True, None, False, 1

    def input_packet(self, recipe: int, values: dict) -> None:
        with self.lock:
            self.inputs.update(values)
            self.last_input = time.monotonic()
            if not self.program_running:
                return
            cmd = int(self.inputs.get("input_int_register_0", 0))
            if cmd in REALTIME_COMMANDS:
                self._execute(cmd, recipe)
                self.script_state = 1
            elif cmd == 0:
                if recipe == KICK_RECIPE:
                    self._log("kick")
                self.executing, self.script_state = False, 1
            elif not self.executing:
                self.executing = True
                self._execute(cmd, recipe)
                if self.program_running:
                    self.script_state = 2

    def _double(self, i: int) -> float:
        return float(self.inputs.get(f"input_double_register_{i}", 0.0))

    def _execute(self, cmd: int, recipe: int) -> None:
        name = COMMANDS.get(cmd, f"command_{cmd}")
        self._log("command", name=name, command=cmd, recipe=recipe, doubles=[self._double(i) for i in range(8)])
        if cmd == 10:  # speedL(xd, acceleration, time): held until replaced (the script re-issues speedl)
            self.target = np.array([self._double(i) for i in range(6)])
            self.acceleration = max(self._double(6), 1e-6)
        elif cmd in (15, 33):  # speedStop(a), stopL(a)
            self.target, self.acceleration = np.zeros(6), max(self._double(0), 1e-6)
        elif cmd == 35:  # setWatchdog(min_frequency)
            f = self._double(0)
            self.watchdog_s = 1.0 / f if f > 0 else None
        elif cmd == 31:
            self._safety_stop("protective_stop", "client")
        elif cmd == 36:  # the script writes is_within_safety_limits(pose) to output_int_register_1
            self.answer = int(self.pose_safe)
        elif cmd == 255:
            self._stop_program("stopScript")

    def _stop_program(self, why: str) -> None:
        self.program_running, self.script_state, self.watchdog_s = False, 0, None
        self.target, self.acceleration = np.zeros(6), STOP_DECELERATION
        self._log("program_stopped", reason=why)

    def _safety_stop(self, kind: str, source: str) -> None:
        if self.safety == "emergency_stop":
            return
        self.safety = kind
        self.program_running, self.script_state, self.watchdog_s = False, 0, None
        self.target, self.speed = np.zeros(6), np.zeros(6)
        self._log(kind, source=source)

    def dashboard(self, line: str) -> str:
        with self.lock:
            self._log("dashboard", command=line)
            cmd = line.strip()
            if cmd == "PolyscopeVersion":
                return "URSoftware {}.{}.{}.{} (Jan 01 2024)".format(*self.version)
            if cmd == "get serial number":
                return SERIAL_NUMBER
            if cmd == "is in remote control":
                return "true"
            if cmd == "robotmode":
                return "Robotmode: " + ("POWER_OFF" if self.safety == "emergency_stop" else "RUNNING")
            if cmd in ("safetymode", "safetystatus"):
                return "Safetystatus: " + {"normal": "NORMAL", "protective_stop": "PROTECTIVE_STOP"}.get(
                    self.safety, "ROBOT_EMERGENCY_STOP"
                )
            if cmd == "programState":
                return ("PLAYING" if self.program_running else "STOPPED") + " rtde_control"
            if cmd == "running":
                return f"Program running: {str(self.program_running).lower()}"
            if cmd == "stop":
                if self.program_running:
                    self._stop_program("dashboard stop")
                return "Stopped"
            if cmd == "unlock protective stop":  # the operator's decision: the only way out of a protective stop
                if self.safety == "protective_stop":
                    self.safety = "normal"
                    return "Protective stop releasing"
                return "Cannot unlock protective stop: the robot is not protective stopped"
            if cmd in ("close popup", "close safety popup"):
                return "closing popup" if cmd == "close popup" else "closing safety popup"
            return f"could not understand: '{cmd}'"

    def side(self, request: str):
        with self.lock:
            if request in ("protective_stop", "emergency_stop"):
                self._safety_stop(request, "side channel")
                return True
            if request in ("pose_unsafe", "pose_safe"):  # a safety configuration the robot's pose is outside of
                self.pose_safe = request == "pose_safe"
                return True
            if request == "state":
                return {
                    "pose": self.pose.tolist(),
                    "speed": self.speed.tolist(),
                    "target": self.target.tolist(),
                    "timestamp": self.time,
                    "program_running": self.program_running,
                    "safety": self.safety,
                    "watchdog_s": self.watchdog_s,
                    "script_state": self.script_state,
                }
            if request == "log":
                return list(self.log)
            if request == "script":
                return self.script
            raise ValueError(f"unknown request {request!r}")

    # ---- the controller's clock
    def tick(self, now: float) -> None:
        """Advance the plant to ``now`` (time.monotonic()).

        The step and the reported timestamp come from this one clock reading: reading the clock again under the
        lock (which a packing stream thread may hold for a GIL switch, ~5 ms) made the timestamp run ahead of the
        integrated motion, so rates computed from reported poses and timestamps came out a few percent slow.
        """
        with self.lock:
            dt = max(0.0, now - self.t0 - self.time)
            if self.watchdog_s is not None and self.program_running and now - self.last_input > self.watchdog_s:
                self._log("watchdog", silent_s=round(now - self.last_input, 4))
                self._stop_program("watchdog")
            delta = self.target - self.speed
            step = self.acceleration * dt
            norm = np.linalg.norm(delta)
            self.speed = self.target.copy() if norm <= step else self.speed + delta * (step / norm)
            self.pose = np.asarray(self.plant(dt, self.speed.copy()), float)
            self.time = now - self.t0

    # ---- what RTDE reports
    def output(self, name: str, kind: str):
        t = self.safety
        if name == "timestamp":
            return self.time
        if name in ("actual_TCP_pose", "target_TCP_pose"):
            return self.pose.tolist()
        if name in ("actual_TCP_speed", "target_TCP_speed"):
            return self.speed.tolist()
        if name == "robot_mode":  # 7 RUNNING, 3 POWER_OFF
            return 3 if t == "emergency_stop" else 7
        if name in ("safety_mode", "safety_status"):  # 1 NORMAL, 3 PROTECTIVE_STOP, 7 ROBOT_EMERGENCY_STOP
            return {"normal": 1, "protective_stop": 3}.get(t, 7)
        if name == "safety_status_bits":  # bit 0 normal, 2 protective stopped, 6 robot e-stopped, 7 e-stopped
            return {"normal": 1, "protective_stop": 1 << 2}.get(t, (1 << 6) | (1 << 7))
        if name == "robot_status_bits":  # bit 0 power on, bit 1 program running
            return (0 if t == "emergency_stop" else 1) | (2 if self.program_running else 0)
        if name == "runtime_state":  # 1 STOPPED, 2 PLAYING, 4 PAUSED (a protective stop pauses the program)
            return 2 if self.program_running else 4 if t == "protective_stop" else 1
        if name == "output_int_register_0":
            return self.script_state if self.program_running else 0
        if name == "output_int_register_1":
            return self.answer
        if name in ("speed_scaling", "target_speed_fraction", "speed_scaling_combined"):
            return 1.0
        if name.startswith("input_"):
            return self.inputs.get(name, _zero(kind))
        return _zero(kind)


def _pack(kinds: list[str], values: list) -> bytes:
    flat = []
    for value in values:
        flat.extend(value if isinstance(value, list) else [value])
    return struct.pack(">" + "".join(FORMATS[k] for k in kinds), *flat)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("peer closed")
        data += chunk
    return data


class _RTDESession:
    """One RTDE client: its recipes, its replies and its data stream."""

    def __init__(self, sock: socket.socket, controller: _Controller):
        self.sock, self.ctl = sock, controller
        self.send_lock = threading.Lock()
        self.outputs: list[tuple[int, float, list[str], list[str]]] = []  # id, period, names, types
        self.inputs: dict[int, tuple[list[str], list[str]]] = {}
        self.started = threading.Event()

    def send(self, kind: int, payload: bytes = b"") -> None:
        with self.send_lock:
            self.sock.sendall(struct.pack(">HB", len(payload) + 3, kind) + payload)

    def serve(self) -> None:
        threading.Thread(target=self.stream, daemon=True).start()
        try:
            while True:
                size, kind = struct.unpack(">HB", _recv_exact(self.sock, 3))
                self.handle(kind, _recv_exact(self.sock, size - 3))
        except (OSError, ConnectionError, struct.error):
            pass
        finally:
            self.started.clear()
            self.sock.close()

    def handle(self, kind: int, payload: bytes) -> None:
        if kind == PROTOCOL_VERSION:
            self.send(kind, struct.pack(">B", struct.unpack(">H", payload)[0] in (1, 2)))
        elif kind == URCONTROL_VERSION:
            self.send(kind, struct.pack(">IIII", *self.ctl.version))
        elif kind == SETUP_OUTPUTS:
            (frequency,) = struct.unpack(">d", payload[:8])
            names = [n for n in payload[8:].decode().split(",") if n]  # ur_rtde ends the list with a comma
            kinds = [variable_type(n) or "NOT_FOUND" for n in names]
            recipe = len(self.outputs) + 1
            self.ctl_log("rtde_outputs", recipe=recipe, frequency=frequency, names=names)
            self.outputs.append((recipe, 1.0 / (frequency if frequency > 0 else 125.0), names, kinds))
            self.send(kind, struct.pack(">B", recipe) + ",".join(kinds).encode())
        elif kind == SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            kinds = [variable_type(n) or "NOT_FOUND" for n in names]
            recipe = len(self.inputs) + 1
            self.ctl_log("rtde_inputs", recipe=recipe, names=names)
            self.inputs[recipe] = (names, kinds)
            self.send(kind, struct.pack(">B", recipe) + ",".join(kinds).encode())
        elif kind == START:
            self.send(kind, b"\x01")
            self.started.set()
        elif kind == PAUSE:
            self.started.clear()
            self.send(kind, b"\x01")
        elif kind == DATA:
            recipe = payload[0]
            names, kinds = self.inputs[recipe]
            flat = struct.unpack(">" + "".join(FORMATS[k] for k in kinds), payload[1:])
            values, i = {}, 0
            for name, k in zip(names, kinds, strict=True):
                n = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}.get(k, 1)
                values[name] = list(flat[i : i + n]) if n > 1 else flat[i]
                i += n
            self.ctl.input_packet(recipe, values)
        else:
            self.ctl_log("rtde_unhandled", kind=kind, payload=payload[:64].hex())

    def ctl_log(self, event: str, **fields) -> None:
        with self.ctl.lock:
            self.ctl._log(event, **fields)

    def stream(self) -> None:
        due: dict[int, float] = {}
        while True:
            if not self.started.wait(0.5):
                if self.sock.fileno() < 0:
                    return
                continue
            now = time.monotonic()
            for recipe, period, names, kinds in list(self.outputs):
                if now >= due.get(recipe, 0.0) and "NOT_FOUND" not in kinds:
                    due[recipe] = max(due.get(recipe, now) + period, now)
                    with self.ctl.lock:
                        values = [self.ctl.output(n, k) for n, k in zip(names, kinds, strict=True)]
                    try:
                        self.send(DATA, struct.pack(">B", recipe) + _pack(kinds, values))
                    except OSError:
                        return
            time.sleep(max(0.0, min(due.values(), default=now + 0.01) - time.monotonic()))


def _serve_dashboard(conn: socket.socket, ctl: _Controller) -> None:
    with conn, contextlib.suppress(OSError):
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buffer = b""
        while chunk := conn.recv(4096):
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                conn.sendall(ctl.dashboard(line.decode(errors="replace")).encode() + b"\n")


_PROGRAM_END = re.compile(r"^end\s*$", re.M)


def _serve_script(conn: socket.socket, ctl: _Controller) -> None:
    """The script port: a program counts as arrived once a top-level ``end`` closes its ``def``."""
    with conn, contextlib.suppress(OSError):
        text = ""
        while chunk := conn.recv(65536):
            text += chunk.decode(errors="replace")
            if re.search(r"^def ", text, re.M) and _PROGRAM_END.search(text):
                ctl.script_arrived(text)
                text = ""


def _accept(server: socket.socket, handler, ctl: _Controller, clients: list) -> None:
    while True:
        try:
            conn, _ = server.accept()
        except OSError:
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        clients.append(conn)
        threading.Thread(target=handler, args=(conn, ctl), daemon=True).start()


def _plant_loop(ctl: _Controller, stop: threading.Event) -> None:
    while not stop.wait(TICK_S):
        ctl.tick(time.monotonic())


def _listen(host: str) -> list[socket.socket]:
    """Bind the three ports on host, all or none."""
    servers = []
    try:
        for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT):
            server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            servers.append(server)
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind((host, port))
            server.listen(8)
    except OSError:
        for server in servers:
            server.close()
        raise
    return servers


def _listen_somewhere(host: str | None, wait_s: float = 5.0) -> tuple[str, list[socket.socket]]:
    """A given host: wait for its ports (an earlier stand-in may still be closing). None: a free 127/8 address."""
    deadline = time.monotonic() + wait_s
    rng = np.random.default_rng()
    while True:
        candidate = host or "127.{}.{}.{}".format(*rng.integers(1, 255, size=3))
        try:
            return candidate, _listen(candidate)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1 if host else 0.0)


def _server_main(pipe, host: str | None, plant_factory, version) -> None:
    """The stand-in process: listen, then answer the test's side channel until it says stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the test process; it stops us through the pipe
    with contextlib.suppress(OSError):
        os.nice(STANDIN_NICE)
    clients = []
    try:
        ctl = _Controller((plant_factory or IntegratingPlant)(), version)
        host, servers = _listen_somewhere(host)
        handlers = (_serve_dashboard, _serve_script, lambda conn, c: _RTDESession(conn, c).serve())
        for server, handler in zip(servers, handlers, strict=True):
            threading.Thread(target=_accept, args=(server, handler, ctl, clients), daemon=True).start()
    except Exception as e:  # e.g. a port taken for good: tell the test instead of hanging it
        pipe.send(("error", f"{type(e).__name__}: {e}"))
        return
    stop = threading.Event()
    threading.Thread(target=_plant_loop, args=(ctl, stop), daemon=True).start()
    pipe.send(("ready", host))
    try:
        while True:
            request = pipe.recv()
            if request == "stop":
                break
            if request == "reset":  # a fresh controller for the next test, in the same process
                ctl.reset((plant_factory or IntegratingPlant)())
                pipe.send(("ok", True))
                continue
            try:
                pipe.send(("ok", ctl.side(request)))
            except Exception as e:
                pipe.send(("error", f"{type(e).__name__}: {e}"))
    except EOFError:
        pass
    finally:
        stop.set()
        for s in servers + clients:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
        with contextlib.suppress(OSError):
            pipe.send(("stopped", None))


# ----------------------------------------------------------------------------------------------------------------
# The test side.


class URControllerStandIn:
    """Starts and stops the stand-in process and speaks its side channel (a multiprocessing Pipe).

    ``host``: where to listen; the ports are fixed (ur_rtde has no RTDE port argument), so ``None`` picks a free
    address in 127/8 (``self.host`` after ``start()``) and lets stand-ins of parallel test runs coexist.
    ``plant_factory``: picklable, called once in the server process; returns ``plant(dt, tcp_speed) -> tcp_pose``.
    ``controller_version``: what RTDE reports (``CB3`` or ``E_SERIES``; it decides ur_rtde's rate and its
    Dashboard queries).
    """

    def __init__(
        self, host: str | None = HOST, plant_factory: Callable[[], Callable] | None = None, *, controller_version=CB3
    ):
        self.host, self.plant_factory, self.version = host, plant_factory, tuple(controller_version)
        self._process = None
        self._pipe = None
        self._lock = threading.Lock()

    def start(self) -> URControllerStandIn:
        ctx = mp.get_context("spawn")
        self._pipe, child = ctx.Pipe()
        args = (child, self.host, self.plant_factory, self.version)
        self._process = ctx.Process(target=_server_main, args=args, daemon=True)
        self._process.start()
        child.close()
        if not self._pipe.poll(20.0):
            self.stop()
            raise TimeoutError("the UR controller stand-in did not start")
        status, detail = self._pipe.recv()
        if status != "ready":
            self.stop()
            raise RuntimeError(f"the UR controller stand-in could not start on {self.host}: {detail}")
        self.host = detail
        return self

    def stop(self) -> None:
        """Stop the process and free its ports (returns once they are closed)."""
        if self._process is None:
            return
        with contextlib.suppress(OSError, EOFError, BrokenPipeError):
            self._pipe.send("stop")
            if self._pipe.poll(5.0):
                self._pipe.recv()
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(5.0)
        self._pipe.close()
        self._process = self._pipe = None

    def __enter__(self) -> URControllerStandIn:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def request(self, what: str):
        """Side channel: 'protective_stop', 'emergency_stop', 'state', 'log', 'script', or 'reset' (everything
        as just started, a new plant from the factory; clients still connected stay so)."""
        with self._lock:
            self._pipe.send(what)
            if not self._pipe.poll(5.0):
                raise TimeoutError(f"the stand-in did not answer {what!r}")
            status, detail = self._pipe.recv()
        if status != "ok":
            raise RuntimeError(detail)
        return detail

    def protective_stop(self) -> None:
        self.request("protective_stop")

    def emergency_stop(self) -> None:
        self.request("emergency_stop")

    def state(self) -> dict:
        """pose, speed, target (6 each), timestamp, program_running, safety, watchdog_s, script_state."""
        return self.request("state")

    def log(self) -> list[dict]:
        """Everything it received, in order: dicts with t, event (command, dashboard, script, watchdog...)."""
        return self.request("log")

    def commands(self) -> list[str]:
        """The names of the control-script commands it executed, in order."""
        return [e["name"] for e in self.log() if e["event"] == "command"]

    def script(self) -> str:
        return self.request("script")


if __name__ == "__main__":  # python -m tests.standins.ur_controller: serve until Ctrl-C (to try a client by hand)
    with URControllerStandIn() as standin:
        print(f"UR controller stand-in on {HOST}: dashboard {DASHBOARD_PORT}, RTDE {RTDE_PORT}, script {SCRIPT_PORT}")
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
