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
body is absent, not tracked, or its frame is older than ``max_age``, the
signals that must stop the robot.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from natnet import DataDescriptions, DataFrame, NatNetClient, Version
from natnet.packet_buffer import PacketBuffer

NAT_FRAMEOFDATA = 7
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
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-9:  # also catches NaN
        raise ValueError(f"quaternion {(x, y, z, w)} has no orientation (norm {n:.3g})")
    x, y, z, w = x / n, y / n, z / n, w / n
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
    mid-exposure to transmit in seconds, known only when the server's clock frequency is given.
    An untracked body may carry no orientation: its ``rotation`` is then all NaN.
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

    def age(self, now: float | None = None) -> float:
        """Seconds since the frame arrived (``now`` on the ``time.monotonic()`` clock)."""
        return (time.monotonic() if now is None else now) - self.received

    @property
    def exposure(self) -> float | None:
        """When the cameras took the frame, on the ``time.monotonic()`` clock (network transit not counted)."""
        return None if self.latency is None else self.received - self.latency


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


class TrackingLost(Exception):
    """The pose a caller needs is not there, not tracked, or too old; ``reason`` says which."""

    def __init__(self, reason: str, body_id: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.body_id = body_id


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


def convert_frame(
    df: DataFrame,
    axes: AxisMap | None = None,
    *,
    received: float | None = None,
    clock_frequency: float | None = None,
) -> Frame:
    """natnet's DataFrame as coplay's Frame (coplay's axes, monotonic arrival time)."""
    axes = AxisMap.y_up() if axes is None else axes
    received = time.monotonic() if received is None else received
    s = df.suffix
    latency = None
    if clock_frequency and s.stamp_transmit is not None and s.stamp_camera_mid_exposure is not None:
        latency = (s.stamp_transmit - s.stamp_camera_mid_exposure) / clock_frequency
    bodies = {}
    for rb in df.rigid_bodies or ():
        valid = bool(rb.tracking_valid) if rb.tracking_valid is not None else True  # NatNet < 2.6 does not say
        try:
            rotation = axes.rotation(rb.rot)
        except ValueError:  # Motive may send a zero quaternion for a body it lost
            rotation, valid = np.full((3, 3), np.nan), False
        bodies[rb.id_num] = BodyPose(
            id=rb.id_num,
            position=_frozen(axes.position(rb.pos)),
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
        )
    markers = tuple(
        LabeledMarker(m.id_num, _frozen(axes.position(m.pos)), bool(m.param is not None and m.occluded))
        for m in df.labeled_markers or ()
    )
    return Frame(df.prefix.frame_number, bodies, markers, received, s.timestamp, latency, df)


def decode_frame(
    payload: bytes,
    version: Version | str | Iterable[int] = (3, 0),
    *,
    axes: AxisMap | None = None,
    received: float | None = None,
    clock_frequency: float | None = None,
) -> Frame:
    """Decode a FRAMEOFDATA payload (the packet without its 4-byte header) with natnet's parser."""
    df = DataFrame.read_from_buffer(PacketBuffer(bytes(payload)), _version(version))
    return convert_frame(df, axes, received=received, clock_frequency=clock_frequency)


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


class OptiTrackMocap:
    """A NatNet client keeping Motive's latest frame, in coplay's axes.

    ``start()`` connects and leaves natnet's own receive threads running (``run_async``: blocking
    receives, so a frame is converted as soon as it arrives); the frame callback never raises into
    them. Everything read from here is a snapshot taken under a lock. If the stream stops, for any
    reason, frames age and ``require`` refuses: the safe failure.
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
        max_age: float = 0.1,
        clock_frequency: float | None = None,
    ):
        self.server, self.local = server, local
        self.multicast, self.multicast_address = multicast, multicast_address
        self.command_port, self.data_port = command_port, data_port
        self.axes = AxisMap.y_up() if axes is None else axes
        self.max_age = float(max_age)
        self.clock_frequency = clock_frequency  # Motive's tick rate, for BodyPose.latency; natnet does not report it
        self.body_names: dict[int, str] = {}
        self.errors = 0  # frames whose conversion failed (dropped)
        self._client: NatNetClient | None = None
        self._frame: Frame | None = None
        self._count = 0  # frames received, for wait_for_frame (frame numbers may repeat on replay)
        self._cond = threading.Condition()

    def _where(self) -> str:
        mode = f"multicast {self.multicast_address}" if self.multicast else "unicast"
        return f"NatNet server {self.server} (command port {self.command_port}, data port {self.data_port}, {mode})"

    def start(self, timeout: float = 5.0) -> OptiTrackMocap:
        """Connect (waiting up to ``timeout`` s for SERVERINFO), ask for model names, start receiving."""
        if self._client is not None:
            return self
        client = NatNetClient(
            server_ip_address=self.server,
            local_ip_address=self.local,
            multicast_address=self.multicast_address,
            command_port=self.command_port,
            data_port=self.data_port,
            use_multicast=self.multicast,
        )
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        try:
            client.connect(timeout=timeout)
        except TimeoutError:
            raise TimeoutError(
                f"no answer from {self._where()} within {timeout} s, local address {self.local}: "
                "is Motive running with streaming on, in this mode, on these ports?"
            ) from None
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
    def server_info(self):
        """natnet's ServerInfo (application name, server and NatNet versions) once connected."""
        return None if self._client is None else self._client.server_info

    def _on_frame(self, df: DataFrame) -> None:
        received = time.monotonic()
        try:
            frame = convert_frame(df, self.axes, received=received, clock_frequency=self.clock_frequency)
        except Exception:  # a raise here would end natnet's receive thread
            with self._cond:
                self.errors += 1
            return
        with self._cond:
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

    def wait_for_frame(self, timeout: float = 1.0, *, after: int | None = None) -> Frame:
        """The next frame to arrive (or, with ``after``, the latest once its number exceeds it).

        Raises TimeoutError when none comes within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            count = self._count

            def ready() -> bool:
                if after is not None:
                    return self._frame is not None and self._frame.frame_number > after
                return self._count > count

            if not self._cond.wait_for(ready, timeout=max(0.0, deadline - time.monotonic())):
                what = "new frame" if after is None else f"frame after {after}"
                raise TimeoutError(f"no {what} from {self._where()} within {timeout} s")
            return self._frame

    def require(self, body_id: int, now: float | None = None) -> BodyPose:
        """The body's pose from the latest frame, or TrackingLost if it cannot be trusted now."""
        frame = self.latest()
        if frame is None:
            raise TrackingLost("no frame yet", body_id)
        now = time.monotonic() if now is None else now
        age = now - frame.received
        if age > self.max_age:
            raise TrackingLost(f"body {body_id} frame {age:.3g} s old (limit {self.max_age:.3g} s)", body_id)
        pose = frame.bodies.get(body_id)
        if pose is None:
            raise TrackingLost(f"body {body_id} not in frame {frame.frame_number}", body_id)
        if not pose.tracking_valid:
            raise TrackingLost(f"body {body_id} not tracked (frame {frame.frame_number})", body_id)
        return pose
