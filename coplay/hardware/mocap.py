"""OptiTrack Motive through NatNet: the latest rigid-body poses, in coplay's frame, or a clear refusal.

Frames and axes. coplay's world (the tray's) frame is right-handed with z up,
in metres. Motive streams in its own frame, which is Y-up by default (a body on
a table 1.45 m high has y = 1.45); it can be switched to Z-up in Motive's
streaming settings. Which one the lab uses is a setting, so the mapping is
explicit: an ``AxisMap`` is the rotation ``R`` that takes a vector in Motive's
axes to coplay's, ``p_coplay = R @ p_motive``, and an orientation
``R_body`` (Motive, from its quaternion qx, qy, qz, qw) becomes
``R @ R_body @ R.T``. The default, ``AxisMap.y_up()``, is Motive's default:
Motive (x, y, z) -> coplay (x, -z, y), a +90 degree turn about x.
``AxisMap.z_up()`` is the identity. Only axes are mapped here; where the tray
sits in that frame (an offset, a yaw) is the calibration's business.

Decoding is the ``natnet`` package's (``DataFrame.read_from_buffer``); this
module only converts its frames. ``OptiTrackMocap`` runs a ``NatNetClient``
in the background and keeps the latest frame; ``require(id)`` is what a
control loop calls: it returns the pose or raises ``TrackingLost`` when the
body is absent, not tracked, or its frame is older than ``max_age``; its
subclasses ``BadMeasurement`` when Motive's numbers cannot be a real pose
(non-finite, or absurdly far away) and ``MocapFailed`` when a receive thread
has died. Each is a signal that must stop the robot, and each class's ``kind``
is the truncation reason a trial ends with.

What reaches natnet's decoder is checked first (``_GuardedClient``): packets
from any host but the configured server are dropped (``foreign``), and a packet
that fails to decode is dropped (``errors``) instead of ending the receive
thread. A frame not newer than the latest is dropped too (``out_of_order``), and one numbered newer whose
Motive frame time is not later than the last frame's (a stalled or backward clock: a restarted Motive, a take
played back, a clock resynchronised) is kept with every body marked as no real pose (``stalled_clock``).
"""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from natnet import DataDescriptions, DataFrame, NatNetClient, Version
from natnet.exceptions import NatNetNetworkError
from natnet.packet_buffer import PacketBuffer

from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.core.errors import CoplayError

NAT_FRAMEOFDATA = 7
# m from Motive's origin. A capture volume spans a few metres, so a body reported farther than this is a
# corrupt packet or a diverged solve, never a place the tray or the ball can be.
MAX_DISTANCE = 100.0
_TOLERANCE = 1e-6  # on R R^T = I and det R = 1; a calibration file may round its numbers


class AxisMap:
    """The rotation from Motive's axes to coplay's (z up): ``p_coplay = matrix @ p_motive``."""

    def __init__(self, matrix: Iterable[Iterable[float]]):
        m = np.array(matrix, dtype=float)
        if m.shape != (3, 3):
            raise ValueError(f"AxisMap needs a 3x3 matrix, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise ValueError("AxisMap matrix has non-finite entries")
        off = float(np.max(np.abs(m @ m.T - np.eye(3))))
        if off > _TOLERANCE:
            raise ValueError(f"AxisMap matrix is not orthonormal (R R^T differs from I by up to {off:.3g})")
        det = float(np.linalg.det(m))
        if abs(det - 1.0) > _TOLERANCE:
            raise ValueError(f"AxisMap matrix has determinant {det:+.3g}, not +1: a reflection, not a rotation")
        m.setflags(write=False)
        self.matrix = m

    @classmethod
    def y_up(cls) -> AxisMap:
        """Motive's default, Y up: Motive (x, y, z) -> coplay (x, -z, y)."""
        return cls([[1, 0, 0], [0, 0, -1], [0, 1, 0]])

    @classmethod
    def z_up(cls) -> AxisMap:
        """Motive streaming Z up: the axes already agree."""
        return cls(np.eye(3))

    def position(self, p: Iterable[float]) -> np.ndarray:
        """A point or vector in Motive's axes, in coplay's."""
        return self.matrix @ np.asarray(p, dtype=float).reshape(3)

    def rotation(self, q: Iterable[float]) -> np.ndarray:
        """Motive's orientation quaternion (qx, qy, qz, qw) as a rotation matrix in coplay's frame."""
        return self.matrix @ quaternion_matrix(q) @ self.matrix.T

    def to_dict(self) -> dict[str, Any]:
        return {"motive_to_coplay": self.matrix.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AxisMap:
        if "motive_to_coplay" not in d:
            raise ValueError(f"AxisMap dict needs 'motive_to_coplay' (a 3x3 matrix), got keys {sorted(d)}")
        return cls(d["motive_to_coplay"])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AxisMap) and bool(np.array_equal(self.matrix, other.matrix))

    def __hash__(self) -> int:
        return hash(self.matrix.tobytes())

    def __repr__(self) -> str:
        return f"AxisMap({self.matrix.tolist()})"


def quaternion_matrix(q: Iterable[float]) -> np.ndarray:
    """The rotation matrix of a quaternion given as (qx, qy, qz, qw), Motive's order; normalised first."""
    given = tuple(float(v) for v in q)
    if not all(math.isfinite(v) for v in given):
        raise ValueError(f"quaternion {given} is not finite")
    # Scaled by its largest component before squaring: squares of huge components would overflow to inf,
    # and inf / inf is NaN.
    scale = max(abs(v) for v in given)
    x, y, z, w = (v / scale for v in given) if scale > 0 else given
    unit = math.sqrt(x * x + y * y + z * z + w * w)
    if not scale * unit > 1e-9:
        raise ValueError(f"quaternion {given} has no orientation (norm {scale * unit:.3g})")
    x, y, z, w = x / unit, y / unit, z / unit, w / unit
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class BodyPose:
    """One rigid body in one frame, in coplay's frame.

    ``received`` is ``time.monotonic()`` when the frame arrived here; ``mocap_timestamp`` is
    Motive's frame time (s). ``stamp_*`` are Motive's high-resolution clock ticks (NatNet 3.0+)
    at the cameras' mid-exposure, at data arrival in Motive and at transmit; ``latency`` is
    mid-exposure to transmit in seconds, known only when the server's clock frequency is given;
    ``assumed_latency`` stands in for it when it is not (see ``measured``).
    An untracked body may carry no orientation: its ``rotation`` is then all NaN. ``problem`` says why
    Motive's numbers cannot be a real pose (non-finite, or farther than ``MAX_DISTANCE``); such a body
    carries NaN ``position`` and ``rotation`` and is never ``trusted``.
    """

    id: int
    position: np.ndarray
    rotation: np.ndarray
    tracking_valid: bool
    frame_number: int
    received: float
    mocap_timestamp: float
    marker_error: float | None = None
    stamp_mid_exposure: int | None = None
    stamp_data_received: int | None = None
    stamp_transmit: int | None = None
    latency: float | None = None
    assumed_latency: float = DEFAULT_TIMING.assumed_latency
    problem: str | None = None

    @property
    def trusted(self) -> bool:
        """Motive says it is tracked and its numbers are a possible pose."""
        return self.tracking_valid and self.problem is None

    def age(self, now: float | None = None) -> float:
        """Seconds since the frame arrived (``now`` on the ``time.monotonic()`` clock)."""
        return (time.monotonic() if now is None else now) - self.received

    @property
    def exposure(self) -> float | None:
        """When the cameras took the frame, on the ``time.monotonic()`` clock (network transit not counted)."""
        return None if self.latency is None else self.received - self.latency

    @property
    def taken(self) -> tuple[float, float]:
        """The earliest and the latest time the cameras can have taken the frame (``time.monotonic()``): the
        latest from Motive's exposure-to-transmit when its clock is known (the network's transit then uncounted),
        the earliest from ``assumed_latency``, the worst case that covers the network too."""
        latest = self.received - (self.latency or 0.0)
        return min(latest, self.received - self.assumed_latency), latest

    @property
    def measured(self) -> float:
        """When the cameras took the frame, on the ``time.monotonic()`` clock: from ``latency`` when known,
        else from ``assumed_latency`` (a worst case, so the measurement is taken to be older, not newer)."""
        return self.received - (self.assumed_latency if self.latency is None else self.latency)


@dataclass(frozen=True, eq=False)
class LabeledMarker:
    """A labeled marker in coplay's frame; ``occluded`` means Motive filled it in rather than saw it."""

    id: int
    position: np.ndarray
    occluded: bool


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded FRAMEOFDATA: bodies by id, labeled markers, and when and how it was taken."""

    frame_number: int
    bodies: Mapping[int, BodyPose]
    markers: tuple[LabeledMarker, ...]
    received: float
    mocap_timestamp: float
    latency: float | None = None
    raw: DataFrame | None = field(default=None, repr=False)


class MocapUnreachable(CoplayError, OSError):
    """The NatNet server cannot be resolved or reached, or its local ports cannot be opened."""


class MocapTimeout(MocapUnreachable, TimeoutError):
    """Motive did not answer, or sent no frame, within the wait."""


class TrackingLost(CoplayError):
    """The pose a caller needs is not there, not tracked, or too old; ``reason`` says which.

    ``kind`` is the truncation reason a trial ends with; the subclasses name theirs.
    """

    kind = "tracking_lost"

    def __init__(self, reason: str, body_id: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.body_id = body_id

    # Whole, with its body, when it comes back from the real-time process.
    def __reduce__(self) -> tuple[type[TrackingLost], tuple[str, int | None]]:
        return type(self), (self.reason, self.body_id)


class BadMeasurement(TrackingLost):
    """Motive sent numbers for the body that cannot be a real pose (non-finite, or absurdly far away)."""

    kind = "bad_measurement"


class MocapFailed(TrackingLost):
    """The mocap itself has stopped working: a NatNet receive thread has died, so no frame can arrive.

    Not restarted automatically: the thread died for a reason coplay did not foresee and the client's state
    is unknown, so the session ends (``mocap_failed``) and the operator looks at it before starting again.
    """

    kind = "mocap_failed"


def _version(version: Version | str | Iterable[int]) -> Version:
    # natnet's Version compares only as many components as the shorter one has (Version(4) >= Version(4, 1)
    # holds), so always hand it four.
    if isinstance(version, Version):
        parts = version.components
    elif isinstance(version, str):
        parts = tuple(int(p) for p in version.split("."))
    else:
        parts = tuple(int(p) for p in version)
    return Version(*(tuple(parts) + (0, 0, 0, 0))[:4])


def _seconds(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number of seconds >= 0, got {value!r}")
    return value


def _numbers(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in values) + ")"  # float32 0.9 reads 0.9, not 0.8999999761581421


def measurement_problem(position: Iterable[float], quaternion: Iterable[float]) -> str | None:
    """Why a body's position (m) and quaternion, as Motive sent them, cannot be a real pose; None if they can."""
    p, q = tuple(float(v) for v in position), tuple(float(v) for v in quaternion)
    if not all(math.isfinite(v) for v in p):
        return f"position {_numbers(p)} is not finite"
    if not all(math.isfinite(v) for v in q):
        return f"quaternion {_numbers(q)} is not finite"
    distance = math.hypot(*p)  # hypot does not overflow where the sum of squares would
    if distance > MAX_DISTANCE:
        return f"position {distance:.3g} m from the origin (limit {MAX_DISTANCE:g} m)"
    return None


def _latency(suffix: Any, clock_frequency: float | None) -> float | None:
    mid, transmit = suffix.stamp_camera_mid_exposure, suffix.stamp_transmit
    if not clock_frequency or mid is None or transmit is None or transmit < mid:
        return None  # unknown; stamps that run backwards say nothing either
    return (transmit - mid) / clock_frequency


def convert_frame(
    df: DataFrame,
    axes: AxisMap | None = None,
    *,
    received: float | None = None,
    clock_frequency: float | None = None,
    assumed_latency: float = DEFAULT_TIMING.assumed_latency,
) -> Frame:
    """natnet's DataFrame as coplay's Frame (coplay's axes, monotonic arrival time).

    A body whose numbers cannot be a real pose gets a ``problem`` and NaN position and rotation.
    """
    axes = AxisMap.y_up() if axes is None else axes
    received = time.monotonic() if received is None else received
    assumed_latency = _seconds("assumed_latency", assumed_latency)
    s = df.suffix
    latency = _latency(s, clock_frequency)
    bodies = {}
    for rb in df.rigid_bodies or ():
        valid = bool(rb.tracking_valid) if rb.tracking_valid is not None else True  # NatNet < 2.6 does not say
        problem = measurement_problem(rb.pos, rb.rot)
        if problem is not None:
            position, rotation = np.full(3, np.nan), np.full((3, 3), np.nan)
        else:
            position = axes.position(rb.pos)
            try:
                rotation = axes.rotation(rb.rot)
            except ValueError:  # Motive may send a zero quaternion for a body it lost
                rotation, valid = np.full((3, 3), np.nan), False
        bodies[rb.id_num] = BodyPose(
            id=rb.id_num,
            position=_frozen(position),
            rotation=_frozen(rotation),
            tracking_valid=valid,
            frame_number=df.prefix.frame_number,
            received=received,
            mocap_timestamp=s.timestamp,
            marker_error=rb.marker_error,
            stamp_mid_exposure=s.stamp_camera_mid_exposure,
            stamp_data_received=s.stamp_data_received,
            stamp_transmit=s.stamp_transmit,
            latency=latency,
            assumed_latency=assumed_latency,
            problem=problem,
        )
    markers = tuple(
        LabeledMarker(m.id_num, _frozen(axes.position(m.pos)), bool(m.param is not None and m.occluded))
        for m in df.labeled_markers or ()
    )
    return Frame(df.prefix.frame_number, bodies, markers, received, s.timestamp, latency, df)


def _refused(frame: Frame, problem: str) -> Frame:
    """``frame`` with every body marked as no real pose (``problem``): served, and refused by ``require``."""
    nan = _frozen(np.full(3, np.nan)), _frozen(np.full((3, 3), np.nan))
    bodies = {
        i: dataclasses.replace(b, position=nan[0], rotation=nan[1], problem=problem) for i, b in frame.bodies.items()
    }
    return dataclasses.replace(frame, bodies=bodies)


def decode_frame(
    payload: bytes,
    version: Version | str | Iterable[int] = (3, 0),
    *,
    axes: AxisMap | None = None,
    received: float | None = None,
    clock_frequency: float | None = None,
    assumed_latency: float = DEFAULT_TIMING.assumed_latency,
) -> Frame:
    """Decode a FRAMEOFDATA payload (the packet without its 4-byte header) with natnet's parser."""
    df = DataFrame.read_from_buffer(PacketBuffer(bytes(payload)), _version(version))
    return convert_frame(df, axes, received=received, clock_frequency=clock_frequency, assumed_latency=assumed_latency)


def decode_packet(packet: bytes, version: Version | str | Iterable[int] = (3, 0), **kwargs: Any) -> Frame:
    """Decode a whole FRAMEOFDATA packet (header included), checking its header first."""
    if len(packet) < 4:
        raise ValueError(f"NatNet packet of {len(packet)} bytes has no header")
    message_id = int.from_bytes(packet[0:2], "little")
    size = int.from_bytes(packet[2:4], "little")
    if message_id != NAT_FRAMEOFDATA:
        raise ValueError(f"NatNet packet has message id {message_id}, not FRAMEOFDATA ({NAT_FRAMEOFDATA})")
    if size != len(packet) - 4:
        raise ValueError(f"NatNet packet header says {size} payload bytes, packet has {len(packet) - 4}")
    return decode_frame(packet[4:], version, **kwargs)


class _GuardedClient(NatNetClient):
    """natnet's client, checking each packet before natnet decodes it, and keeping what ended a receive thread.

    natnet 0.3.0 receives and decodes a packet in one private method, ``__process_socket``: it throws the
    source address away, and a packet that fails to decode (struct.error on a truncated frame,
    UnicodeDecodeError on a malformed name) raises out of it and ends the receive thread for good. natnet is
    pinned (0.3.0, pyproject.toml), so this overrides that method by its name-mangled name,
    ``_NatNetClient__process_socket``, and calls natnet's ``__process_message`` the same way; a natnet
    upgrade must re-check both.
    """

    def __init__(self, *, server_host: str, on_drop: Callable[[str], None], **kwargs: Any):
        super().__init__(server_ip_address=server_host, **kwargs)
        self._server_host = server_host
        self._on_drop = on_drop  # called with the counter a dropped packet goes to: "foreign" or "errors"
        self.failures: dict[str, BaseException] = {}  # by socket ("data", "command"): what ended its thread

    def _NatNetClient__process_socket(
        self, in_socket: socket.socket, recv_buffer_size: int = 64 * 1024, send_keep_alive: bool = False
    ) -> bool:
        try:
            return self._receive(in_socket, recv_buffer_size, send_keep_alive)
        except BaseException as exc:  # not a bad packet (a socket error, a failed keep-alive): the thread ends
            self.failures[self._socket_name(in_socket)] = exc
            raise

    def _receive(self, in_socket: socket.socket, recv_buffer_size: int, send_keep_alive: bool) -> bool:
        """natnet's per-packet step, with the checks; True when a packet was taken (kept or dropped)."""
        if send_keep_alive:
            self.send_request(self.NAT_KEEPALIVE)
        try:
            data, (host, _port) = in_socket.recvfrom(recv_buffer_size)
        except (BlockingIOError, TimeoutError):
            return False
        if not data:
            return False
        if host != self._server_host:
            self._on_drop("foreign")  # another host on the network, or another Motive on the same group
        elif len(data) < 4 or len(data) - 4 < int.from_bytes(data[2:4], "little"):
            self._on_drop("errors")  # shorter than its header says: truncated
        else:
            try:
                self._NatNetClient__process_message(PacketBuffer(data))
            except Exception:  # a packet natnet cannot decode: dropped, the thread lives on
                self._on_drop("errors")
        return True

    def _socket_name(self, in_socket: socket.socket) -> str:
        return "data" if in_socket is self._NatNetClient__data_socket else "command"

    def shutdown(self) -> None:
        """natnet's shutdown, which raises on a socket that has already failed; every socket is closed either way."""
        try:
            super().shutdown()
        except OSError:
            for sock in (self._NatNetClient__command_socket, self._NatNetClient__data_socket):
                if sock is not None:
                    sock.close()

    def stopped_thread(self) -> str | None:
        """The socket ("data" or "command") whose receive thread is not running, or None while both are."""
        threads = {"data": self._NatNetClient__data_thread, "command": self._NatNetClient__command_thread}
        for name, thread in threads.items():
            if thread is None or not thread.is_alive():
                return name
        return None


class OptiTrackMocap:
    """A NatNet client keeping Motive's latest frame, in coplay's axes.

    ``start()`` connects and leaves natnet's own receive threads running (``run_async``: blocking
    receives, so a frame is converted as soon as it arrives). Everything read from here is a snapshot
    taken under a lock. Dropped, and counted: packets from any host but ``server`` (``foreign``), packets
    that fail to decode and frames that fail to convert (``errors``), frames not newer than the latest
    (``out_of_order``: serving one would hand out an older pose as the newest). If the stream stops, frames
    age and ``require`` refuses: the safe failure. If a receive thread dies anyway, ``require`` raises
    ``MocapFailed`` and the session must end with ``mocap_failed``: nothing restarts the thread, because why
    it died and what state the client is in are unknown, and that is for the operator to look at.

    ``timing`` (``LabTiming``) gives ``max_age`` (s), how old the latest frame may be before ``require`` refuses;
    ``assumed_latency`` (s), the delay from the cameras' exposure to arrival here that ``BodyPose.measured``
    assumes when Motive's clock rate (``clock_frequency``) is not given, a worst case; and the waits of ``start``
    (``mocap_connect_timeout``) and ``wait_for_frame`` (``frame_wait``).
    """

    def __init__(
        self,
        server: str = "127.0.0.1",
        local: str = "127.0.0.1",
        *,
        multicast: bool = True,
        multicast_address: str = "239.255.42.99",
        command_port: int = 1510,
        data_port: int = 1511,
        axes: AxisMap | None = None,
        clock_frequency: float | None = None,
        timing: LabTiming = DEFAULT_TIMING,
    ):
        self.server, self.local = server, local
        self.multicast, self.multicast_address = multicast, multicast_address
        self.command_port, self.data_port = command_port, data_port
        self.axes = AxisMap.y_up() if axes is None else axes
        self.clock_frequency = clock_frequency  # Motive's tick rate, for BodyPose.latency; natnet does not report it
        self.timing = timing  # its max_age and assumed_latency are finite seconds >= 0: LabTiming checks them
        self.body_names: dict[int, str] = {}
        self.errors = 0  # packets that failed to decode, frames or descriptions that failed to convert (dropped)
        self.out_of_order = 0  # frames numbered no higher than the latest (dropped)
        self.foreign = 0  # packets from a host other than the server (dropped)
        self.stalled_clock = 0  # frames numbered newer whose Motive time is not later (kept, every body refused)
        self._client: _GuardedClient | None = None
        self._frame: Frame | None = None
        self._count = 0  # frames kept, for wait_for_frame
        self._cond = threading.Condition()

    def _where(self) -> str:
        mode = f"multicast {self.multicast_address}" if self.multicast else "unicast"
        return f"NatNet server {self.server} (command port {self.command_port}, data port {self.data_port}, {mode})"

    def _server_host(self) -> str:
        # Once, at start: recvfrom reports the sender as an IPv4 address, so that is what packets are checked against.
        try:
            return socket.gethostbyname(self.server)
        except OSError as exc:
            raise MocapUnreachable(
                f"cannot resolve the NatNet server {self.server!r} to an IPv4 address: {exc}"
            ) from exc

    def start(self, timeout: float | None = None) -> OptiTrackMocap:
        """Connect (waiting up to ``timeout`` s, ``timing.mocap_connect_timeout`` by default, for SERVERINFO), ask
        for model names, start receiving."""
        if self._client is not None:
            return self
        timeout = self.timing.mocap_connect_timeout if timeout is None else timeout
        client = _GuardedClient(
            server_host=self._server_host(),
            on_drop=self._drop,
            local_ip_address=self.local,
            multicast_address=self.multicast_address,
            command_port=self.command_port,
            data_port=self.data_port,
            use_multicast=self.multicast,
        )
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        with self._cond:
            self._frame = None  # a new connection is a new stream: its frame numbers may start over
        try:
            client.connect(timeout=timeout)
        except TimeoutError:
            raise MocapTimeout(
                f"no answer from {self._where()} within {timeout} s, local address {self.local}: "
                "is Motive running with streaming on, in this mode, on these ports?"
            ) from None
        except (NatNetNetworkError, OSError) as error:  # a port in use, an address that is not this host's
            client.shutdown()
            cause = getattr(error, "inner_error", error)
            raise MocapUnreachable(f"cannot open the NatNet ports for {self._where()}: {cause}") from error
        try:
            client.request_modeldef()
            client.run_async()
        except BaseException:
            client.shutdown()
            raise
        self._client = client
        return self

    def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.shutdown()

    def __enter__(self) -> OptiTrackMocap:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def server_info(self) -> Any:
        """natnet's ServerInfo (application name, server and NatNet versions) once connected."""
        return None if self._client is None else self._client.server_info

    def _drop(self, counter: str) -> None:
        """Count a dropped packet or frame under ``counter`` ("errors", "out_of_order" or "foreign")."""
        with self._cond:
            setattr(self, counter, getattr(self, counter) + 1)

    def _on_frame(self, df: DataFrame) -> None:
        received = time.monotonic()
        try:
            frame = convert_frame(
                df,
                self.axes,
                received=received,
                clock_frequency=self.clock_frequency,
                assumed_latency=self.timing.assumed_latency,
            )
        except Exception:  # a raise here would end natnet's receive thread
            self._drop("errors")
            return
        with self._cond:
            last = self._frame
            if last is not None and frame.frame_number <= last.frame_number:
                self.out_of_order += 1
                return
            if last is not None and frame.mocap_timestamp and last.mocap_timestamp:
                if not frame.mocap_timestamp > last.mocap_timestamp:
                    self.stalled_clock += 1
                    why = (f"Motive's frame time did not advance ({last.mocap_timestamp:.6f} s in frame "
                           f"{last.frame_number}, then {frame.mocap_timestamp:.6f} s)")  # fmt: skip
                    frame = _refused(frame, why)
            self._frame = frame
            self._count += 1
            self._cond.notify_all()

    def _on_descriptions(self, descriptions: DataDescriptions) -> None:
        try:
            names = {d.id_num: d.name for d in descriptions.rigid_bodies}
        except Exception:
            names = None
        with self._cond:
            if names is None:
                self.errors += 1
            else:
                self.body_names = names

    def latest(self) -> Frame | None:
        with self._cond:
            return self._frame

    @property
    def frame_number(self) -> int | None:
        frame = self.latest()
        return None if frame is None else frame.frame_number

    def body(self, body_id: int) -> BodyPose | None:
        """The body in the latest frame, whatever its state (``require`` is the checked way)."""
        frame = self.latest()
        return None if frame is None else frame.bodies.get(body_id)

    def markers(self) -> list[LabeledMarker]:
        frame = self.latest()
        return [] if frame is None else list(frame.markers)

    def wait_for_frame(self, timeout: float | None = None, *, after: int | None = None) -> Frame:
        """The next frame to arrive (or, with ``after``, the latest once its number exceeds it).

        Raises TimeoutError when none comes within ``timeout`` s (``timing.frame_wait`` by default).
        """
        timeout = self.timing.frame_wait if timeout is None else timeout
        deadline = time.monotonic() + timeout
        with self._cond:
            count = self._count

            def ready() -> Frame | None:
                frame = self._frame
                if frame is None:
                    return None
                if after is not None:
                    return frame if frame.frame_number > after else None
                return frame if self._count > count else None

            frame = self._cond.wait_for(ready, timeout=max(0.0, deadline - time.monotonic()))
            if frame is None:
                what = "new frame" if after is None else f"frame after {after}"
                raise MocapTimeout(f"no {what} from {self._where()} within {timeout} s{self._dropped()}")
            return frame

    def _dropped(self) -> str:
        """The drop counts, when any, for a refusal's message: they often say why no frame came."""
        counts = {"foreign": self.foreign, "undecodable": self.errors, "out of order": self.out_of_order}
        parts = [f"{n} {what}" for what, n in counts.items() if n]
        return f" (dropped so far: {', '.join(parts)})" if parts else ""

    def _check_receiving(self, body_id: int) -> None:
        """MocapFailed if a receive thread of the running client has died: no frame can arrive any more."""
        client = self._client
        if client is None:
            return
        name = client.stopped_thread()
        if name is None:
            return
        failure = client.failures.get(name)
        cause = f"it raised {failure!r}" if failure is not None else "it was stopped without an error"
        raise MocapFailed(
            f"the NatNet receive thread for the {name} socket of {self._where()} has died ({cause}); "
            "it is not restarted: end the session and have the operator look",
            body_id,
        )

    def require(self, body_id: int, now: float | None = None) -> BodyPose:
        """The body's pose from the latest frame, or TrackingLost (or a subclass) if it cannot be trusted now.

        MocapFailed: a receive thread has died. TrackingLost: no frame yet, the latest arrived more than
        ``max_age`` ago (the stream stopped), the body is missing or not tracked. BadMeasurement: Motive's
        numbers for it cannot be a real pose.
        """
        self._check_receiving(body_id)
        frame = self.latest()
        if frame is None:
            raise TrackingLost(f"no frame yet{self._dropped()}", body_id)
        now = time.monotonic() if now is None else now
        age = now - frame.received
        max_age = self.timing.max_age
        if age > max_age:
            raise TrackingLost(
                f"body {body_id} frame {age:.3g} s old (limit {max_age:.3g} s){self._dropped()}", body_id
            )
        pose = frame.bodies.get(body_id)
        if pose is None:
            raise TrackingLost(f"body {body_id} not in frame {frame.frame_number}", body_id)
        if not pose.tracking_valid:
            raise TrackingLost(f"body {body_id} not tracked (frame {frame.frame_number})", body_id)
        if pose.problem is not None:
            raise BadMeasurement(f"body {body_id} {pose.problem} (frame {frame.frame_number})", body_id)
        return pose
