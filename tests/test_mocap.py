"""coplay.hardware.mocap against real Motive packets and a Motive stand-in in its own process."""

import dataclasses
import json
import math
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from coplay.clock.timing import LabTiming
from coplay.hardware.mocap import (
    MAX_DISTANCE,
    AxisMap,
    BadMeasurement,
    MocapFailed,
    OptiTrackMocap,
    TrackingLost,
    convert_frame,
    decode_frame,
    decode_packet,
    quaternion_matrix,
)
from tests.standins.motive import (
    CLOCK_HZ,
    EXPOSURE_TO_TRANSMIT,
    FRAMEOFDATA,
    MODELDEF,
    RECORDED,
    Body,
    Marker,
    MotiveStandIn,
    Orbit,
    Scene,
    encode_frame,
    encode_modeldef,
    packet,
    recorded_packets,
)

Y_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
ASSUMED_LATENCY = LabTiming().assumed_latency  # what a pose assumes when Motive's clock rate is not given


def rotate(q, v):
    """v rotated by the quaternion q = (qx, qy, qz, qw), by the Hamilton product q v q*: independent of the matrix."""

    def mul(a, b):
        (ax, ay, az, aw), (bx, by, bz, bw) = a, b
        return (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        )

    q = np.asarray(q, float) / np.linalg.norm(q)
    conj = (-q[0], -q[1], -q[2], q[3])
    return np.array(mul(mul(q, (*v, 0.0)), conj)[:3])


def assert_rotation_matches(rotation, q_motive, axes=Y_UP):
    """rotation (coplay's frame) turns every mapped vector as q turns it in Motive's frame."""
    for v in np.eye(3):
        np.testing.assert_allclose(rotation @ (axes @ v), axes @ rotate(q_motive, v), atol=1e-6)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)


def packets_by_frame():
    return {int.from_bytes(p[4:8], "little"): p for p in recorded_packets()}


def server_clock_frequency():
    """Motive's high-resolution clock rate, from the recorded SERVERINFO (natnet 0.3.0 does not read it)."""
    payload = (RECORDED / "serverinfo_packet_v3.bin").read_bytes()[4:]
    return struct.unpack_from("<Q", payload, 264)[0]


# --- the real Motive frames, decoded by natnet ------------------------------------------------------------


def test_real_frame_decodes_and_maps_y_up_to_z_up():
    raw = packets_by_frame()[162734]
    frame = decode_packet(raw, (3, 0), received=100.0, clock_frequency=server_clock_frequency())
    assert frame.frame_number == 162734
    assert list(frame.bodies) == [2]
    body = frame.bodies[2]
    assert body.tracking_valid and body.frame_number == 162734
    # Motive (0.174, 1.447, -0.734), y up -> coplay (0.174, 0.734, 1.447): 1.447 m up is z
    np.testing.assert_allclose(body.position, [0.174, 0.734, 1.447], atol=5e-4)
    q = frame.raw.rigid_bodies[0].rot
    np.testing.assert_allclose(q, [-0.055, 0.510, 0.044, -0.857], atol=5e-4)
    assert_rotation_matches(body.rotation, q)
    assert len(frame.markers) == 6 and not any(m.occluded for m in frame.markers)
    assert body.mocap_timestamp == pytest.approx(1356.1167, abs=1e-4)
    assert body.received == 100.0 and body.age(now=100.25) == pytest.approx(0.25)
    # the suffix's clock stamps: mid-exposure to transmit, 18204 ticks at 3.31 MHz
    assert body.stamp_transmit - body.stamp_mid_exposure == 18204
    assert body.latency == pytest.approx(18204 / 3312787) and 0.005 < body.latency < 0.006
    assert body.exposure == pytest.approx(100.0 - body.latency)
    assert body.measured == pytest.approx(100.0 - body.latency)


def test_real_frame_with_an_occluded_marker():
    frame = decode_frame(packets_by_frame()[269007][4:], (3, 0))
    assert frame.frame_number == 269007 and list(frame.bodies) == [7]
    body = frame.bodies[7]
    assert body.tracking_valid
    np.testing.assert_allclose(body.position, [-0.154, -0.471, 0.283], atol=5e-4)
    q = frame.raw.rigid_bodies[0].rot
    np.testing.assert_allclose(q, [0.0, 0.0, 0.005, -1.0], atol=5e-4)
    assert_rotation_matches(body.rotation, q)
    assert [m.occluded for m in frame.markers] == [True, False, False, False]
    assert frame.markers[0].id == 458754
    assert frame.mocap_timestamp == pytest.approx(8966.9)
    assert body.latency is None  # no clock frequency given


def test_z_up_axes_leave_motive_coordinates_alone():
    frame = decode_frame(packets_by_frame()[162734][4:], (3, 0), axes=AxisMap.z_up())
    np.testing.assert_allclose(frame.bodies[2].position, [0.174, 1.447, -0.734], atol=5e-4)


def test_decode_packet_checks_the_header():
    raw = packets_by_frame()[162734]
    with pytest.raises(ValueError, match="not FRAMEOFDATA"):
        decode_packet((RECORDED / "modeldef_packet_v3.bin").read_bytes())
    with pytest.raises(ValueError, match="payload bytes"):
        decode_packet(raw[:-3])


def test_a_short_version_is_not_read_as_a_later_one():
    """natnet's Version(4) compares equal to Version(4, 1); decode_frame pads versions so 4 means 4.0."""
    payload = encode_frame(5, [Body(1, (0.1, 0.2, 0.3))], [], (4, 0))
    frame = decode_frame(payload, (4,), axes=AxisMap.z_up())
    np.testing.assert_allclose(frame.bodies[1].position, [0.1, 0.2, 0.3], atol=1e-6)
    frame = decode_frame(encode_frame(6, [Body(1, (0.1, 0.2, 0.3))], [], (4, 1)), "4.1", axes=AxisMap.z_up())
    assert frame.frame_number == 6 and 1 in frame.bodies


# --- AxisMap ---------------------------------------------------------------------------------------------


def test_axis_map_y_up_is_a_quarter_turn_about_x():
    axes = AxisMap.y_up()
    np.testing.assert_array_equal(axes.matrix, Y_UP)
    np.testing.assert_allclose(axes.position([0, 1, 0]), [0, 0, 1])  # Motive's up is coplay's up
    np.testing.assert_allclose(axes.position([0, 0, 1]), [0, -1, 0])
    np.testing.assert_allclose(axes.position([1, 0, 0]), [1, 0, 0])
    # a turn about Motive's up (y) is a turn about coplay's up (z), same sense
    half = np.sqrt(0.5)
    np.testing.assert_allclose(axes.rotation([0, half, 0, half]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(axes.rotation([0, 0, 0, 1]), np.eye(3))
    assert AxisMap(np.eye(3)) == AxisMap.z_up() != axes


@pytest.mark.parametrize(
    "matrix, problem",
    [
        (np.eye(3) * 2, "not orthonormal"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, -1]], "determinant -1"),
        ([[1, 0], [0, 1]], "3x3"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, np.nan]], "non-finite"),
        ([[1, 0, 0], [0, 0.9, -0.1], [0, 0.1, 0.9]], "not orthonormal"),
    ],
)
def test_axis_map_rejects_what_is_not_a_rotation(matrix, problem):
    with pytest.raises(ValueError, match=problem):
        AxisMap(matrix)


def test_axis_map_round_trips_through_a_calibration_file():
    c, s = np.cos(0.3), np.sin(0.3)
    yawed = AxisMap(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ Y_UP)
    for axes in (AxisMap.y_up(), AxisMap.z_up(), yawed):
        again = AxisMap.from_dict(json.loads(json.dumps(axes.to_dict())))
        assert again == axes
    with pytest.raises(ValueError, match="motive_to_coplay"):
        AxisMap.from_dict({"matrix": np.eye(3).tolist()})
    with pytest.raises(ValueError, match="determinant"):
        AxisMap.from_dict({"motive_to_coplay": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]})


def test_quaternion_matrix_normalises_and_refuses_a_zero_quaternion():
    np.testing.assert_allclose(quaternion_matrix([0, 0, 0, 2]), np.eye(3))
    with pytest.raises(ValueError, match="no orientation"):
        quaternion_matrix([0, 0, 0, 0])


def test_an_untracked_body_with_a_zero_quaternion_decodes_as_not_valid():
    frame = decode_frame(encode_frame(1, [Body(4, (1, 2, 3), (0, 0, 0, 0))], [], (3, 0)), (3, 0))
    assert not frame.bodies[4].tracking_valid and np.isnan(frame.bodies[4].rotation).all()


def test_quaternion_matrix_survives_huge_components_and_refuses_non_finite_ones():
    half = np.sqrt(0.5)
    np.testing.assert_allclose(quaternion_matrix([0, 1e300, 0, 1e300]), quaternion_matrix([0, half, 0, half]))
    with pytest.raises(ValueError, match="not finite"):
        quaternion_matrix([0, np.inf, 0, 1])


def test_the_refusals_name_their_truncation_reason():
    assert TrackingLost.kind == "tracking_lost"
    assert BadMeasurement.kind == "bad_measurement" and issubclass(BadMeasurement, TrackingLost)
    assert MocapFailed.kind == "mocap_failed" and issubclass(MocapFailed, TrackingLost)  # `except TrackingLost` stops


# A decoded frame whose one body the property test replaces: natnet's own DataFrame, numbers it could not carry.
TEMPLATE = decode_frame(encode_frame(1, [Body(1, (0.1, 1.0, 0.2))], [], (3, 0)), (3, 0)).raw
ANY_FLOAT = st.floats()  # NaN, both infinities, subnormals, every finite double


@settings(max_examples=400, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.tuples(*[ANY_FLOAT] * 3), st.tuples(*[ANY_FLOAT] * 4), st.booleans())
def test_no_non_finite_or_absurd_pose_is_ever_served(position, quaternion, tracked):
    rb = dataclasses.replace(TEMPLATE.rigid_bodies[0], pos=position, rot=quaternion, tracking_valid=tracked)
    df = dataclasses.replace(TEMPLATE, rigid_bodies=(rb,))
    finite = all(math.isfinite(v) for v in position + quaternion)
    assume(not (finite and math.isclose(math.hypot(*quaternion), 1e-9, rel_tol=1e-6)))  # the zero-norm cut-off
    sound = tracked and finite and math.hypot(*position) <= MAX_DISTANCE and math.hypot(*quaternion) > 1e-9

    mocap = OptiTrackMocap(timing=LabTiming(max_age=1.0))
    mocap._on_frame(df)  # as natnet's receive thread would
    received = mocap.latest().received
    if sound:
        pose = mocap.require(1, now=received)
        assert np.isfinite(pose.position).all() and np.linalg.norm(pose.position) <= MAX_DISTANCE
        np.testing.assert_allclose(pose.position, Y_UP @ position, rtol=1e-12, atol=1e-300)
        q = np.array(quaternion) / np.max(np.abs(quaternion))  # scaled as rotate() cannot take 1e300 squared
        assert_rotation_matches(pose.rotation, q)
        assert np.linalg.det(pose.rotation) == pytest.approx(1.0)
    else:
        far = finite and math.hypot(*position) > MAX_DISTANCE
        expected = BadMeasurement if tracked and (not finite or far) else TrackingLost
        with pytest.raises(TrackingLost) as lost:
            mocap.require(1, now=received)
        assert type(lost.value) is expected
    assert mocap.body(1).trusted == convert_frame(df).bodies[1].trusted == sound


def test_measured_is_when_the_cameras_took_the_frame_known_or_assumed():
    raw = packets_by_frame()[162734]
    known = decode_packet(raw, (3, 0), received=100.0, clock_frequency=server_clock_frequency()).bodies[2]
    assert known.measured == pytest.approx(100.0 - known.latency)
    unknown = decode_packet(raw, (3, 0), received=100.0).bodies[2]
    assert unknown.latency is None and unknown.assumed_latency == ASSUMED_LATENCY == 0.15
    assert unknown.measured == pytest.approx(100.0 - ASSUMED_LATENCY)
    df = decode_packet(raw, (3, 0)).raw
    assert convert_frame(df, received=100.0, assumed_latency=0.25).bodies[2].measured == pytest.approx(99.75)

    mocap = OptiTrackMocap(timing=LabTiming(max_age=0.1, assumed_latency=0.3))
    mocap._on_frame(df)
    # staleness counts from arrival (is the stream still coming?), not from the assumed exposure 0.35 s ago
    pose = mocap.require(2, now=mocap.latest().received + 0.05)
    assert pose.assumed_latency == 0.3 and pose.measured == pytest.approx(pose.received - 0.3)
    for wrong in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="assumed_latency must be a finite number of seconds >= 0"):
            OptiTrackMocap(timing=LabTiming(assumed_latency=wrong))


# --- OptiTrackMocap against the stand-in -----------------------------------------------------------------

Q_YAW = (0.0, float(np.sin(0.2)), 0.0, float(np.cos(0.2)))  # 0.4 rad about Motive's y (up)
Q_TILT = tuple(float(v) for v in np.array([0.3, -0.2, 0.1, 0.9]) / np.linalg.norm([0.3, -0.2, 0.1, 0.9]))
SCENE = Scene(
    bodies=(Body(1, (0.5, 1.2, -0.3), Q_YAW, name="tray"), Body(3, (-0.2, 0.9, 0.4), Q_TILT, name="ball")),
    markers=(Marker(65537, (0.51, 1.21, -0.29)), Marker(65538, (0.49, 1.19, -0.31), occluded=True)),
)


def connect(standin, **kwargs):
    return OptiTrackMocap(**standin.client_kwargs(), **kwargs).start(timeout=5.0)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "version, multicast",
    [((3, 0), True), ((3, 0), False), ((3, 1), True), ((4, 0), False), ((4, 1), True), ((4, 1), False), ((4, 2), True)],
    ids=lambda p: ".".join(map(str, p)) if isinstance(p, tuple) else ("multicast" if p else "unicast"),
)
def test_receives_the_poses_the_standin_sends(version, multicast):
    with MotiveStandIn(version, multicast, ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        frame = mocap.wait_for_frame(5.0)
        assert mocap.server_info.nat_net_protocol_version.components == (*version, 0, 0)
        assert set(frame.bodies) == {1, 3}
        for sent in SCENE.bodies:
            pose = mocap.require(sent.id)
            np.testing.assert_allclose(pose.position, Y_UP @ sent.position, atol=1e-6)
            assert_rotation_matches(pose.rotation, sent.quaternion)
            assert pose.tracking_valid and pose.age() < 1.0
            assert pose.latency is None and pose.exposure is None  # no clock frequency given
            assert pose.measured == pytest.approx(pose.received - ASSUMED_LATENCY)
        np.testing.assert_allclose(mocap.require(1).position, [0.5, 0.3, 1.2], atol=1e-6)  # y up -> z up
        markers = mocap.markers()
        assert [(m.id, m.occluded) for m in markers] == [(65537, False), (65538, True)]
        np.testing.assert_allclose(markers[0].position, Y_UP @ [0.51, 1.21, -0.29], atol=1e-6)
        # frames keep coming, in order
        later = mocap.wait_for_frame(2.0, after=frame.frame_number + 5)
        assert later.frame_number > frame.frame_number + 5
        deadline = time.monotonic() + 2.0
        while mocap.body_names != {1: "tray", 3: "ball"} and time.monotonic() < deadline:
            time.sleep(0.01)
        assert mocap.body_names == {1: "tray", 3: "ball"}
        assert mocap.errors == mocap.out_of_order == mocap.foreign == 0  # nothing good is dropped


@pytest.mark.timeout(60)
def test_receives_the_replayed_motive_frames():
    packets = packets_by_frame()
    with MotiveStandIn((3, 0), ports=(0, 0), replay=[packets[162734]]) as standin, connect(standin) as mocap:
        frame = mocap.wait_for_frame(5.0, after=0)
        pose = mocap.require(2, now=frame.received)
        assert pose.frame_number == 162734
        assert pose.position[2] == pytest.approx(1.447, abs=5e-4)
        # The replay repeats frame 162734 verbatim: a repeat is no newer, so it is dropped and the frame ages
        # until require refuses, as it would if a looping Motive take started its numbers over.
        assert eventually(lambda: mocap.out_of_order >= 3)
        time.sleep(mocap.timing.max_age + 0.05)
        with pytest.raises(TrackingLost, match=r"body 2 frame 0\.\d+ s old .*out of order"):
            mocap.require(2)
        assert mocap.frame_number == 162734
        standin.replay([packets[269007]])
        frame = mocap.wait_for_frame(2.0, after=200000)
        assert frame.frame_number == 269007 and frame.markers[0].occluded
        assert mocap.require(7, now=frame.received).tracking_valid


def eventually(check, timeout=2.0):
    """Whether check() holds within timeout s (the receive threads count what arrives)."""
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@pytest.mark.timeout(60)
def test_moving_a_body_moves_its_pose():
    with (
        MotiveStandIn((4, 1), True, ports=(0, 0), scene=SCENE) as standin,
        connect(standin, axes=AxisMap.z_up(), clock_frequency=CLOCK_HZ) as m,
    ):
        m.wait_for_frame(5.0)
        pose = m.require(1)
        assert pose.latency == pytest.approx(EXPOSURE_TO_TRANSMIT)  # the suffix stamps, in seconds
        assert pose.measured == pytest.approx(pose.received - EXPOSURE_TO_TRANSMIT)
        applied = standin.set_body(3, position=(0.25, 0.5, 0.75))
        m.wait_for_frame(2.0, after=applied - 1)
        np.testing.assert_allclose(m.require(3).position, [0.25, 0.5, 0.75], atol=1e-6)
        applied = standin.set_body(9, position=(1.0, 2.0, 3.0))  # a new body appears
        m.wait_for_frame(2.0, after=applied - 1)
        np.testing.assert_allclose(m.require(9).position, [1.0, 2.0, 3.0], atol=1e-6)
        with pytest.raises(ValueError, match="no field"):
            standin.set_body(3, colour="red")


@pytest.mark.timeout(60)
def test_a_scene_callable_drives_the_bodies_in_the_server_process():
    orbit = Orbit(5, center=(0.1, 1.0, -0.2), radius=0.3, period=1.0)
    with MotiveStandIn((4, 0), ports=(0, 0), scene=orbit) as standin, connect(standin) as mocap:
        first = mocap.wait_for_frame(5.0).bodies[5]
        later = mocap.wait_for_frame(2.0, after=first.frame_number + 20).bodies[5]
        for pose in (first, later):  # on the circle about the up axis, which is coplay's z
            np.testing.assert_allclose(pose.position[2], 1.0, atol=1e-6)
            assert np.hypot(pose.position[0] - 0.1, pose.position[1] - 0.2) == pytest.approx(0.3, abs=1e-5)
            heading = pose.rotation @ [1, 0, 0]  # the body turns as it goes round: its x axis stays radial
            np.testing.assert_allclose(heading * 0.3, pose.position - [0.1, 0.2, 1.0], atol=1e-5)
        assert np.linalg.norm(later.position - first.position) > 0.05


@pytest.mark.timeout(60)
@pytest.mark.parametrize("multicast", [True, False], ids=["multicast", "unicast"])
def test_tracking_loss_stops_require(multicast):
    with MotiveStandIn((3, 0), multicast, ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        mocap.wait_for_frame(5.0)
        assert mocap.require(3).tracking_valid

        applied = standin.set_body(3, tracking_valid=False)
        mocap.wait_for_frame(2.0, after=applied - 1)
        with pytest.raises(TrackingLost, match="body 3 not tracked") as lost:
            mocap.require(3)
        assert lost.value.body_id == 3 and "not tracked" in lost.value.reason
        assert mocap.body(3) is not None and not mocap.body(3).tracking_valid
        mocap.require(1)  # the other body is fine

        applied = standin.remove_body(3)
        mocap.wait_for_frame(2.0, after=applied - 1)
        with pytest.raises(TrackingLost, match="body 3 not in frame"):
            mocap.require(3)
        assert mocap.body(3) is None
        with pytest.raises(TrackingLost, match="body 42 not in frame"):
            mocap.require(42)

        applied = standin.set_body(3, tracking_valid=True)  # back in view
        mocap.wait_for_frame(2.0, after=applied - 1)
        assert mocap.require(3).tracking_valid

        standin.pause()  # Motive stops sending
        time.sleep(0.05)
        last = mocap.frame_number
        time.sleep(mocap.timing.max_age + 0.05)
        assert mocap.frame_number == last
        with pytest.raises(TrackingLost, match=r"body 1 frame 0\.\d+ s old \(limit 0\.1 s\)"):
            mocap.require(1)
        with pytest.raises(TimeoutError, match="no new frame"):
            mocap.wait_for_frame(0.2)

        standin.resume()
        mocap.wait_for_frame(2.0)
        assert mocap.require(1).tracking_valid


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "change, problem",
    [
        (dict(position=(math.nan, 0.9, 0.4)), r"position \(nan, 0\.9, 0\.4\) is not finite"),
        (dict(position=(1e30, 0.9, 0.4)), r"position 1e\+30 m from the origin \(limit 100 m\)"),
        (dict(position=(0.0, 150.0, 0.0)), r"position 150 m from the origin \(limit 100 m\)"),
        (dict(quaternion=(0.0, math.inf, 0.0, 1.0)), r"quaternion \(0, inf, 0, 1\) is not finite"),
    ],
    ids=["nan position", "1e30 position", "150 m away", "inf quaternion"],
)
def test_impossible_poses_are_refused_as_bad_measurements(change, problem):
    with MotiveStandIn((3, 0), ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        mocap.wait_for_frame(5.0)
        applied = standin.set_body(3, **change)
        frame = mocap.wait_for_frame(2.0, after=applied - 1)
        with pytest.raises(BadMeasurement, match=rf"body 3 {problem} \(frame \d+\)") as bad:
            mocap.require(3, now=frame.received)
        assert bad.value.kind == "bad_measurement" and bad.value.body_id == 3
        pose = mocap.body(3)
        assert pose.tracking_valid and not pose.trusted  # Motive said tracked; the numbers say otherwise
        assert np.isnan(pose.position).all() and np.isnan(pose.rotation).all()
        mocap.require(1, now=frame.received)  # the other body is fine
        applied = standin.set_body(3, position=(-0.2, 0.9, 0.4), quaternion=Q_TILT)
        frame = mocap.wait_for_frame(2.0, after=applied - 1)
        np.testing.assert_allclose(mocap.require(3, now=frame.received).position, Y_UP @ [-0.2, 0.9, 0.4], atol=1e-6)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("version, multicast", [((3, 0), True), ((4, 1), False)], ids=["3.0-multicast", "4.1-unicast"])
def test_undecodable_packets_are_dropped_and_counted_and_frames_keep_coming(version, multicast):
    with MotiveStandIn(version, multicast, ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        mocap.wait_for_frame(5.0)
        assert eventually(lambda: mocap.body_names == {1: "tray", 3: "ball"})
        payload = encode_frame(10**6, SCENE.bodies, [], version)
        half_a_packet = packet(FRAMEOFDATA, payload)[: len(payload) // 2]  # its header says more is coming
        half_a_frame = packet(FRAMEOFDATA, payload[: len(payload) // 2])  # the header agrees: natnet runs out
        bad_name = packet(MODELDEF, encode_modeldef(SCENE.bodies, version).replace(b"tray", b"\xff\xfeay"))
        standin.send_raw(half_a_packet, half_a_frame)  # where frames go: the data or the command thread
        standin.send_raw(bad_name, to="clients")  # the command thread: UnicodeDecodeError in natnet
        assert eventually(lambda: mocap.errors == 3), f"{mocap.errors} errors counted, not 3"
        first = mocap.wait_for_frame(2.0)
        later = mocap.wait_for_frame(2.0, after=first.frame_number + 5)  # both threads live on
        assert later.frame_number < 10**6  # no part of the broken frame was served
        for body in SCENE.bodies:
            np.testing.assert_allclose(mocap.require(body.id, now=later.received).position, Y_UP @ body.position)
        assert mocap.body_names == {1: "tray", 3: "ball"}  # the malformed MODELDEF changed nothing


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the thread's death, expected
@pytest.mark.parametrize(
    "multicast, how",
    [(True, "data socket closed"), (False, "command socket closed"), (True, "threads stopped")],
)
def test_a_receive_thread_that_died_fails_require_at_once(multicast, how):
    with MotiveStandIn((3, 0), multicast, ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        mocap.wait_for_frame(5.0)
        client = mocap._client  # behind the mocap's back: natnet's own sockets and threads
        if how == "threads stopped":
            client.stop_async()
            expected = r"receive thread for the data socket .* \(it was stopped without an error\)"
        else:
            name = how.split()[0]
            thread = getattr(client, f"_NatNetClient__{name}_thread")
            getattr(client, f"_NatNetClient__{name}_socket").close()  # the socket fails under the thread
            thread.join(5.0)
            assert not thread.is_alive()
            expected = rf"receive thread for the {name} socket .* \(it raised OSError\(9, 'Bad file descriptor'\)\)"
        frame = mocap.latest()
        # refused even at a moment the latest frame counts as fresh: no waiting for it to age
        with pytest.raises(MocapFailed, match=expected + r"; it is not restarted") as failed:
            mocap.require(1, now=frame.received)
        assert failed.value.kind == "mocap_failed" and isinstance(failed.value, TrackingLost)
        with pytest.raises(MocapFailed):
            mocap.require(1)


@pytest.mark.timeout(60)
def test_out_of_order_frames_are_dropped_and_counted():
    with MotiveStandIn((3, 0), ports=(0, 0), scene=SCENE) as standin, connect(standin, axes=AxisMap.z_up()) as mocap:
        mocap.wait_for_frame(5.0)
        applied = standin.pause()
        n = mocap.wait_for_frame(2.0, after=applied - 2).frame_number
        assert n == applied - 1  # the last frame it sent
        burst = [
            packet(FRAMEOFDATA, encode_frame(k, [Body(1, (k - n, 0.0, 0.0))], [], (3, 0))) for k in range(n + 10, n, -1)
        ]
        standin.send_raw(*burst)  # n+10 first, then n+9 ... n+1: late frames
        mocap.wait_for_frame(2.0, after=n)
        time.sleep(0.2)  # for the late ones to arrive
        frame = mocap.latest()
        assert frame.frame_number == n + 10
        assert eventually(lambda: mocap.out_of_order == 9), f"{mocap.out_of_order} dropped, not 9"
        np.testing.assert_allclose(mocap.require(1, now=frame.received).position, [10.0, 0.0, 0.0])
        standin.resume()  # its numbers go on from n+1: dropped until they pass n+10
        frame = mocap.wait_for_frame(2.0, after=n + 10)
        assert frame.frame_number == n + 11 and set(frame.bodies) == {1, 3}
        assert mocap.out_of_order == 19


@pytest.mark.timeout(60)
@pytest.mark.parametrize("clock", ["stalled", "backward"])
def test_frames_whose_motive_time_stalls_or_runs_back_are_refused_as_bad_measurements(clock):
    """Frames 25 to 29 stamped 999.999 s down to 999.995 s (or all 999.999 s) after frame 24 at 1000.000 s: each is
    newer by its number, and none is a newer measurement. A frame whose time advances again is served as before."""
    with MotiveStandIn((3, 0), ports=(0, 0), scene=SCENE) as standin, connect(standin, axes=AxisMap.z_up()) as mocap:
        mocap.wait_for_frame(5.0)
        applied = standin.pause()
        n = mocap.wait_for_frame(2.0, after=applied - 2).frame_number
        base = n + 24

        def frame(number: int, timestamp: float) -> bytes:
            return packet(
                FRAMEOFDATA, encode_frame(number, [Body(1, (0.1, 0.0, 0.0))], [], (3, 0), timestamp=timestamp)
            )

        standin.send_raw(frame(base, 1000.0))
        assert mocap.wait_for_frame(2.0, after=base - 1).frame_number == base
        mocap.require(1, now=mocap.latest().received)  # a good frame
        for k in range(1, 6):
            stamp = 1000.0 - 0.001 * k if clock == "backward" else 999.999
            standin.send_raw(frame(base + k, stamp))
            latest = mocap.wait_for_frame(2.0, after=base + k - 1)
            with pytest.raises(BadMeasurement, match="frame time did not advance") as refused:
                mocap.require(1, now=latest.received)
            assert refused.value.kind == "bad_measurement" and not latest.bodies[1].trusted
        assert mocap.stalled_clock == 5 and mocap.out_of_order == 0
        standin.send_raw(frame(base + 6, 1000.1))  # Motive's clock runs on: its frames are measurements again
        latest = mocap.wait_for_frame(2.0, after=base + 5)
        np.testing.assert_allclose(mocap.require(1, now=latest.received).position, [0.1, 0.0, 0.0], atol=1e-6)
        assert mocap.stalled_clock == 5


@pytest.mark.timeout(60)
@pytest.mark.parametrize("multicast", [True, False], ids=["multicast", "unicast"])
def test_frames_from_another_host_are_not_served(multicast):
    with MotiveStandIn((3, 0), multicast, ports=(0, 0), scene=SCENE) as standin, connect(standin) as mocap:
        mocap.wait_for_frame(5.0)
        standin.pause()  # so that nothing but the forged frame could become the latest
        forged = packet(FRAMEOFDATA, encode_frame(10**6, [Body(1, (9.0, 9.0, 9.0))], [], (3, 0)))
        standin.send_raw(forged, source="127.0.0.2")
        with pytest.raises(TimeoutError):
            mocap.wait_for_frame(0.3, after=10**6 - 1)
        assert mocap.foreign == 1
        np.testing.assert_allclose(mocap.body(1).position, Y_UP @ SCENE.bodies[0].position)
        # the same bytes from the server's own address are served: only where they came from was refused
        standin.send_raw(forged)
        frame = mocap.wait_for_frame(2.0, after=10**6 - 1)
        assert frame.frame_number == 10**6
        np.testing.assert_allclose(mocap.require(1, now=frame.received).position, Y_UP @ [9.0, 9.0, 9.0], atol=1e-6)
        assert mocap.foreign == 1


def test_require_before_any_frame_and_on_an_old_frame():
    mocap = OptiTrackMocap(timing=LabTiming(max_age=0.1))
    with pytest.raises(TrackingLost, match="no frame yet"):
        mocap.require(1)
    assert mocap.body(1) is None and mocap.markers() == [] and mocap.frame_number is None
    frame = decode_frame(encode_frame(7, [Body(1, (0, 1, 0))], [], (3, 0)), (3, 0))
    mocap._on_frame(frame.raw)  # as natnet's receive thread would
    pose = mocap.require(1)
    assert pose.frame_number == 7 and mocap.frame_number == 7
    assert mocap.require(1, now=pose.received + 0.05) is pose
    with pytest.raises(TrackingLost, match=r"body 1 frame 0\.25 s old \(limit 0\.1 s\)"):
        mocap.require(1, now=pose.received + 0.25)


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("multicast", [True, False], ids=["multicast", "unicast"])
def test_a_clear_error_when_no_server_answers(multicast):
    port = free_udp_port()
    mocap = OptiTrackMocap(command_port=port, data_port=free_udp_port(), multicast=multicast)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=rf"no answer from NatNet server 127\.0\.0\.1 \(command port {port}, data"):
        mocap.start(timeout=0.3)
    assert time.monotonic() - t0 < 3.0
    mocap.close()
