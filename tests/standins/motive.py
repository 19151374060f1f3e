"""A Motive stand-in: a NatNet 3.x / 4.x server on loopback, in its own process, for the mocap tests.

It answers what ``natnet`` 0.3.0's client sends (CONNECT -> SERVERINFO, REQUEST_MODELDEF -> MODELDEF,
REQUEST_FRAMEOFDATA -> one frame, KEEPALIVE) and streams FRAMEOFDATA at ``rate`` Hz: multicast to
``multicast_address:data_port`` out of the loopback interface, or unicast to every client that has sent
it a CONNECT or a keep-alive (natnet's unicast client reads frames on its command socket). Packets are
laid out the way natnet 0.3.0 reads them; from NatNet 4.1 each list count is followed by the list's
size in bytes and the frame carries an (empty) asset list.

What it streams comes from a *scene*: any picklable callable ``scene(now) -> iterable of Body and
Marker``, called in the server process once per frame with ``now`` in seconds since the server started
(Motive's axes: Y up unless the scene says otherwise). ``Scene`` is the static one, ``Orbit`` a moving
one; both run in the server's process, beside the sockets. Each frame is stamped ``now`` (Motive's frame
time), unless the scene has a method ``frame_time(now)``, called after it: then that says when the bodies it
gave were there (the twin's, ``tests.standins.twin``, whose simulated world can fall behind the clock).
On top of the scene, the test steers the running server through ``MotiveStandIn``:
``set_body(3, tracking_valid=False)``, ``set_body(2, position=(...))``,
``remove_body(3)``, ``set_markers([...])``, ``pause()`` / ``resume()`` (stop and restart frames),
``set_scene(...)``, ``replay(packets)``. Each returns the number of the first frame that shows the change.
``send_raw(*packets, to=..., source=...)`` sends bytes once, verbatim, where frames go or to each client's
command socket, from the server's sockets or from another local address: truncated, malformed, out-of-order
or foreign packets for the client to refuse.

It can also replay recorded packets (``recorded_packets()``: the real Motive 2.1 FRAMEOFDATA packets in
``tests/data/natnet``) verbatim, cycling through them; those are NatNet 3.0, so serve them as (3, 0).
Verbatim means their frame numbers start over with each cycle: a client that drops frames no newer than its
latest serves only the first cycle.

Run by hand: ``python -m tests.standins.motive --version 4.1 --unicast`` streams one body until Ctrl-C.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import os
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tests.standins import STANDIN_NICE

CONNECT, SERVERINFO, REQUEST, RESPONSE, REQUEST_MODELDEF, MODELDEF = 0, 1, 2, 3, 4, 5
REQUEST_FRAMEOFDATA, FRAMEOFDATA, MESSAGESTRING, DISCONNECT, KEEPALIVE = 6, 7, 8, 9, 10
CLOCK_HZ = 10_000_000  # the stand-in's "high-resolution clock", reported in SERVERINFO
EXPOSURE_TO_TRANSMIT = 0.004  # s, the latency its suffix stamps claim
CLIENT_SILENCE = 10.0  # s without a keep-alive before a unicast client is dropped
# The real Motive packets (from python_natnet, BSD-3-Clause: see tests/data/natnet/LICENSE), kept with the tests
# so that they run on any clone.
RECORDED = Path(__file__).resolve().parent.parent / "data" / "natnet"


@dataclass(frozen=True)
class Body:
    """A rigid body as Motive streams it: position (m) and quaternion (qx, qy, qz, qw) in Motive's axes."""

    id: int
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    tracking_valid: bool = True
    marker_error: float = 0.0002
    name: str = ""


@dataclass(frozen=True)
class Marker:
    """A labeled marker (Motive's id: model id << 16 | marker index)."""

    id: int
    position: tuple[float, float, float]
    occluded: bool = False
    size: float = 0.02
    residual: float = 0.0002


@dataclass(frozen=True)
class Scene:
    """The static scene: the same bodies and markers in every frame."""

    bodies: tuple[Body, ...] = ()
    markers: tuple[Marker, ...] = ()

    def __call__(self, now: float) -> list[Body | Marker]:
        return [*self.bodies, *self.markers]


@dataclass(frozen=True)
class Orbit:
    """A moving scene, the shape a twin's is: one body circling about Motive's up (y) axis, ``period`` s a turn."""

    body_id: int
    center: tuple[float, float, float] = (0.0, 1.0, 0.0)
    radius: float = 0.2
    period: float = 2.0

    def __call__(self, now: float) -> list[Body]:
        a = 2 * math.pi * now / self.period
        cx, cy, cz = self.center
        position = (cx + self.radius * math.cos(a), cy, cz - self.radius * math.sin(a))
        return [Body(self.body_id, position, (0.0, math.sin(a / 2), 0.0, math.cos(a / 2)))]


SceneFn = Callable[[float], Iterable[Body | Marker]]


# --- packets, laid out as natnet 0.3.0 reads them --------------------------------------------------------


def _v4(version: Sequence[int]) -> tuple[int, int, int, int]:
    return tuple((tuple(int(v) for v in version) + (0, 0, 0, 0))[:4])


def packet(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def _list(items: Sequence[bytes], version: Sequence[int]) -> bytes:
    data = b"".join(items)
    head = struct.pack("<I", len(items))
    if _v4(version) >= (4, 1):
        head += struct.pack("<I", len(data))
    return head + data


def encode_serverinfo(version, *, app_name="Motive", data_port=1511, multicast=True, group="239.255.42.99") -> bytes:
    """SERVERINFO as Motive sends it (natnet reads only the name and the two versions)."""
    app_version = (3, 0, 0, 0) if _v4(version) >= (4, 0) else (2, 1, 0, 0)
    return (
        app_name.encode()[:255].ljust(256, b"\0")
        + bytes(app_version)
        + bytes(_v4(version))
        + struct.pack("<QHB", CLOCK_HZ, data_port, int(multicast))
        + socket.inet_aton(group)
    )


def encode_modeldef(bodies: Iterable[Body], version) -> bytes:
    """MODELDEF with one rigid-body description per body (no markers)."""
    v = _v4(version)
    out = []
    for b in bodies:
        desc = (b.name or f"Body{b.id}").encode() + b"\0" + struct.pack("<Ii3f", b.id, -1, 0.0, 0.0, 0.0)
        if v >= (4, 2):
            desc += struct.pack("<4f", 0.0, 0.0, 0.0, 1.0)
        desc += struct.pack("<I", 0)  # marker count (3.0+)
        out.append(struct.pack("<I", 1) + (struct.pack("<I", len(desc)) if v >= (4, 1) else b"") + desc)
    return struct.pack("<I", len(out)) + b"".join(out)


def encode_frame(
    frame_number: int,
    bodies: Iterable[Body],
    markers: Iterable[Marker],
    version,
    *,
    timestamp: float = 0.0,
    transmit_ticks: int = 0,
) -> bytes:
    """A FRAMEOFDATA payload (NatNet 3.x or 4.x)."""
    v = _v4(version)
    markers = list(markers)
    positions = [struct.pack("<3f", *m.position) for m in markers]
    marker_sets = [b"all\0" + struct.pack("<I", len(markers)) + b"".join(positions)]
    rigid = [
        struct.pack("<I3f4ffH", b.id, *b.position, *b.quaternion, b.marker_error, int(b.tracking_valid)) for b in bodies
    ]
    labeled = [struct.pack("<I4fHf", m.id, *m.position, m.size, int(m.occluded), m.residual) for m in markers]
    data = struct.pack("<I", frame_number) + _list(marker_sets, v) + _list([], v) + _list(rigid, v)
    data += _list([], v)  # skeletons
    if v >= (4, 1):
        data += _list([], v)  # assets
    data += _list(labeled, v) + _list([], v) + _list([], v)  # labeled markers, force plates, devices
    mid = transmit_ticks - int(EXPOSURE_TO_TRANSMIT * CLOCK_HZ)
    data += struct.pack("<IIdQQQH", 0, 0, timestamp, max(mid, 0), max(transmit_ticks - 1000, 0), transmit_ticks, 0)
    return data


def recorded_packets(directory: Path = RECORDED) -> list[bytes]:
    """The real FRAMEOFDATA packets captured from Motive 2.1 (NatNet 3.0), whole, headers included."""
    paths = sorted(Path(directory).glob("mocapframe_packet*_v3.bin"))
    if not paths:
        raise FileNotFoundError(f"no recorded NatNet frames in {directory}")
    return [p.read_bytes() for p in paths]


# --- the server, in its own process -----------------------------------------------------------------------


class _Server:
    def __init__(self, config: dict, control):
        self.c = config
        self.control = control
        self.version = _v4(config["version"])
        self.scene: SceneFn = config["scene"]
        self.overrides: dict[int, dict] = {}
        self.removed: set[int] = set()
        self.markers: tuple[Marker, ...] | None = None
        self.replay: list[bytes] | None = config["replay"]
        self.paused = False
        self.rate = float(config["rate"])
        self.frame_number = 1
        self.clients: dict[tuple[str, int], float] = {}
        self.t0 = time.monotonic()

        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind((config["host"], config["command_port"]))
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(config["host"]))
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)

    def contents(self, now: float) -> tuple[list[Body], list[Marker]]:
        bodies: dict[int, Body] = {}
        markers: list[Marker] = []
        for item in self.scene(now):
            if isinstance(item, Body):
                bodies[item.id] = item
            else:
                markers.append(item)
        for body_id, changes in self.overrides.items():
            base = bodies.get(body_id, Body(body_id))
            bodies[body_id] = dataclasses.replace(base, **changes)
        for body_id in self.removed:
            bodies.pop(body_id, None)
        return list(bodies.values()), list(markers if self.markers is None else self.markers)

    def frame_packet(self, now: float) -> bytes:
        if self.replay:
            raw = self.replay[(self.frame_number - 1) % len(self.replay)]
        else:
            bodies, markers = self.contents(now)
            frame_time = getattr(self.scene, "frame_time", None)
            stamp = now if frame_time is None else frame_time(now)
            ticks = time.monotonic_ns() * CLOCK_HZ // 1_000_000_000
            payload = encode_frame(
                self.frame_number, bodies, markers, self.version, timestamp=stamp, transmit_ticks=ticks
            )
            raw = packet(FRAMEOFDATA, payload)
        self.frame_number += 1
        return raw

    def send(self, raw: bytes, addr) -> None:
        try:
            self.data.sendto(raw, addr)
        except OSError:  # a unicast client that went away
            pass

    def stream(self, now: float) -> None:
        raw = self.frame_packet(now)
        if self.c["multicast"]:
            self.send(raw, (self.c["multicast_address"], self.c["data_port"]))
        wall = time.monotonic()
        for addr, seen in list(self.clients.items()):
            if wall - seen > CLIENT_SILENCE:
                del self.clients[addr]
            elif not self.c["multicast"]:
                self.cmd.sendto(raw, addr)  # from the command port, where natnet's unicast client listens

    def send_raw(self, packets: Sequence[bytes], to: str, source: str | None) -> str | None:
        """Send packets once, verbatim; an error message when there is no one to send them to."""
        multicast = to == "stream" and self.c["multicast"]
        targets = [(self.c["multicast_address"], self.c["data_port"])] if multicast else list(self.clients)
        if not targets:
            return "no client has connected to the Motive stand-in"
        if source is None:
            sock = self.data if multicast else self.cmd
            for raw in packets:
                for addr in targets:
                    sock.sendto(raw, addr)
            return None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as foreign:
            foreign.bind((source, 0))
            foreign.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.c["host"]))
            for raw in packets:
                for addr in targets:
                    foreign.sendto(raw, addr)
        return None

    def on_request(self, raw: bytes, addr) -> None:
        if len(raw) < 4:
            return
        message_id = struct.unpack_from("<H", raw)[0]
        if message_id == DISCONNECT:
            self.clients.pop(addr, None)
            return
        self.clients[addr] = time.monotonic()
        if message_id == CONNECT:
            info = encode_serverinfo(
                self.version,
                app_name=self.c["app_name"],
                data_port=self.c["data_port"],
                multicast=self.c["multicast"],
                group=self.c["multicast_address"],
            )
            self.cmd.sendto(packet(SERVERINFO, info), addr)
        elif message_id == REQUEST_MODELDEF:
            bodies, _ = self.contents(time.monotonic() - self.t0)
            self.cmd.sendto(packet(MODELDEF, encode_modeldef(bodies, self.version)), addr)
        elif message_id == REQUEST_FRAMEOFDATA:
            self.cmd.sendto(self.frame_packet(time.monotonic() - self.t0), addr)
        elif message_id == REQUEST:
            self.cmd.sendto(packet(RESPONSE, struct.pack("<i", 0)), addr)

    def on_control(self, command: tuple) -> bool:
        """Apply one command from the test; False means stop."""
        kind, *args = command
        if kind == "stop":
            return False
        if kind == "body":
            body_id, changes = args
            fields = {f.name for f in dataclasses.fields(Body)} - {"id"}
            unknown = set(changes) - fields
            if unknown:
                self.control.send(("error", f"Body has no field(s) {sorted(unknown)}"))
                return True
            self.overrides.setdefault(body_id, {}).update(changes)
            self.removed.discard(body_id)
        elif kind == "remove":
            self.overrides.pop(args[0], None)
            self.removed.add(args[0])
        elif kind == "markers":
            self.markers = None if args[0] is None else tuple(args[0])
        elif kind == "scene":
            self.scene, self.overrides, self.removed, self.markers = args[0], {}, set(), None
        elif kind == "pause":
            self.paused = True
        elif kind == "resume":
            self.paused = False
        elif kind == "replay":
            self.replay = None if args[0] is None else list(args[0])
        elif kind == "rate":
            self.rate = float(args[0])
        elif kind == "raw":
            problem = self.send_raw(*args)
            if problem is not None:
                self.control.send(("error", problem))
                return True
        self.control.send(("ok", self.frame_number))
        return True

    def run(self) -> None:
        if self.control is not None:
            self.control.send(("ready", self.cmd.getsockname()[1]))
        waitables = [self.cmd] + ([self.control] if self.control is not None else [])
        next_frame = time.monotonic()
        while True:
            readable, _, _ = select.select(waitables, [], [], max(0.0, next_frame - time.monotonic()))
            if self.cmd in readable:
                raw, addr = self.cmd.recvfrom(65536)
                self.on_request(raw, addr)
            if self.control is not None and self.control in readable:
                try:
                    command = self.control.recv()
                except EOFError:  # the test process is gone
                    return
                if not self.on_control(command):
                    return
            now = time.monotonic()
            if now >= next_frame:
                if not self.paused:
                    self.stream(now - self.t0)
                next_frame = max(next_frame + 1.0 / self.rate, now)


def _serve(config: dict, control) -> None:
    with contextlib.suppress(OSError):
        os.nice(STANDIN_NICE)
    try:
        server = _Server(config, control)
    except Exception as exc:
        control.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        server.run()
    finally:
        server.cmd.close()
        server.data.close()


def _free_udp_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class MotiveStandIn:
    """Start, steer and stop a stand-in server in a spawned process.

    ``ports=(command_port, data_port)``: NatNet's 1510/1511 by default; 0 picks a free port (do that in
    tests). After ``start()``, ``command_port``/``data_port`` are the ports in use and ``client_kwargs()``
    the matching ``OptiTrackMocap`` arguments.
    """

    def __init__(
        self,
        version: Sequence[int] = (3, 0),
        multicast: bool = True,
        ports: tuple[int, int] = (1510, 1511),
        *,
        rate: float = 120.0,
        scene: SceneFn | None = None,
        replay: Sequence[bytes] | None = None,
        host: str = "127.0.0.1",
        multicast_address: str = "239.255.42.99",
        app_name: str = "Motive",
    ):
        if not (3, 0) <= _v4(version)[:2] < (5, 0):
            raise ValueError(f"the stand-in speaks NatNet 3.x and 4.x, not {version}")
        self.version = _v4(version)
        self.multicast = multicast
        self.command_port, self.data_port = ports
        self.host, self.multicast_address = host, multicast_address
        self._config = dict(
            version=self.version,
            multicast=multicast,
            rate=rate,
            scene=Scene() if scene is None else scene,
            replay=None if replay is None else list(replay),
            host=host,
            multicast_address=multicast_address,
            app_name=app_name,
        )
        self._process = None
        self._control = None

    def start(self, timeout: float = 20.0) -> MotiveStandIn:
        if self._process is not None:
            return self
        if self.data_port == 0:
            self.data_port = _free_udp_port(self.host)
        ctx = multiprocessing.get_context("spawn")
        ours, theirs = ctx.Pipe()
        config = dict(self._config, command_port=self.command_port, data_port=self.data_port)
        self._process = ctx.Process(target=_serve, args=(config, theirs), name="motive-standin", daemon=True)
        self._process.start()
        theirs.close()
        self._control = ours
        if not ours.poll(timeout):
            self.stop()
            raise TimeoutError(f"the Motive stand-in did not start within {timeout} s")
        kind, value = ours.recv()
        if kind != "ready":
            self.stop()
            raise RuntimeError(f"the Motive stand-in failed to start: {value}")
        self.command_port = value
        return self

    def stop(self) -> None:
        process, control = self._process, self._control
        self._process = self._control = None
        if control is not None:
            try:
                control.send(("stop",))
            except OSError:
                pass
        if process is not None:
            process.join(5.0)
            if process.is_alive():
                process.terminate()
                process.join(5.0)
        if control is not None:
            control.close()

    def __enter__(self) -> MotiveStandIn:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def client_kwargs(self) -> dict:
        """The OptiTrackMocap arguments that reach this stand-in."""
        return dict(
            server=self.host,
            local=self.host,
            multicast=self.multicast,
            multicast_address=self.multicast_address,
            command_port=self.command_port,
            data_port=self.data_port,
        )

    def _call(self, *command) -> int:
        if self._control is None:
            raise RuntimeError("the Motive stand-in is not running")
        self._control.send(command)
        if not self._control.poll(10.0):
            raise TimeoutError(f"the Motive stand-in did not answer {command[0]!r}")
        kind, value = self._control.recv()
        if kind != "ok":
            raise ValueError(value)
        return value

    def set_body(self, body_id: int, **changes) -> int:
        """Change (or add) a body: any Body field, e.g. ``position=(x, y, z)``, ``tracking_valid=False``."""
        return self._call("body", body_id, changes)

    def remove_body(self, body_id: int) -> int:
        return self._call("remove", body_id)

    def set_markers(self, markers: Iterable[Marker] | None) -> int:
        """Stream these labeled markers instead of the scene's (None: the scene's again)."""
        return self._call("markers", None if markers is None else list(markers))

    def set_scene(self, scene: SceneFn) -> int:
        """Replace the scene (and drop every set_body/remove_body/set_markers change)."""
        return self._call("scene", scene)

    def pause(self) -> int:
        """Stop sending frames (the server still answers requests)."""
        return self._call("pause")

    def resume(self) -> int:
        return self._call("resume")

    def replay(self, packets: Sequence[bytes] | None) -> int:
        """Send these whole packets verbatim, in a cycle, instead of generated frames (None: generate again)."""
        return self._call("replay", None if packets is None else list(packets))

    def set_rate(self, rate: float) -> int:
        return self._call("rate", rate)

    def send_raw(self, *packets: bytes, to: str = "stream", source: str | None = None) -> int:
        """Send whole packets once, verbatim, in order, between the generated frames.

        ``to="stream"``: where frames go (the multicast group, or each unicast client); ``to="clients"``: each
        client's command socket, where SERVERINFO and MODELDEF go. ``source``: a local address to send from
        (e.g. "127.0.0.2", another host as far as the client can tell) instead of the server's own sockets.
        """
        if to not in ("stream", "clients"):
            raise ValueError(f"send_raw sends to 'stream' or 'clients', not {to!r}")
        return self._call("raw", [bytes(p) for p in packets], to, source)


def main(argv: Sequence[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--version", default="3.0", help="NatNet version to speak, e.g. 3.0, 4.0, 4.1")
    parser.add_argument("--unicast", action="store_true", help="unicast instead of multicast")
    parser.add_argument("--command-port", type=int, default=1510)
    parser.add_argument("--data-port", type=int, default=1511)
    parser.add_argument("--rate", type=float, default=120.0)
    parser.add_argument("--replay", action="store_true", help="replay the recorded Motive frames (NatNet 3.0)")
    args = parser.parse_args(argv)
    config = dict(
        version=tuple(int(p) for p in args.version.split(".")),
        multicast=not args.unicast,
        rate=args.rate,
        scene=Scene((Body(1, (0.0, 1.0, 0.0), name="tray"),)),
        replay=recorded_packets() if args.replay else None,
        host="127.0.0.1",
        multicast_address="239.255.42.99",
        app_name="Motive",
        command_port=args.command_port,
        data_port=args.data_port,
    )
    print(f"Motive stand-in (pid {os.getpid()}): NatNet {args.version}, ports {args.command_port}/{args.data_port}")
    server = _Server(config, None)
    try:
        server.run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
