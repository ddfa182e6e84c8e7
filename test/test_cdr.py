"""primitive_wbc.cdr: the raw paths read and write what rclpy's own (de)serializer does."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import Wrench
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from primitive_wbc import cdr
from primitive_wbc.cdr import CdrReader, RawMessage, read_stamp
from primitive_wbc_interfaces.msg import ContactWrenches, RobotState


def _fill_joint_state(m: JointState, rng, names, frame="", n_vel=None) -> JointState:
    m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 1000)), 123456789
    m.header.frame_id = frame
    m.name = names
    m.position = rng.normal(size=len(names)).tolist()
    m.velocity = rng.normal(size=len(names) if n_vel is None else n_vel).tolist()
    m.effort = rng.normal(size=len(names)).tolist()
    return m


def _fill_odometry(m: Odometry, rng, frame="world", child="pelvis") -> tuple[np.ndarray, ...]:
    m.header.frame_id, m.child_frame_id = frame, child
    p, o = m.pose.pose.position, m.pose.pose.orientation
    pose = rng.normal(size=7)
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose
    m.pose.covariance = rng.normal(size=36).tolist()
    twist = rng.normal(size=6)
    lin, ang = m.twist.twist.linear, m.twist.twist.angular
    lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = twist
    return pose, twist


def _wrench_list(values) -> list[Wrench]:
    out = []
    for row in values:
        w = Wrench()
        w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z = row
        out.append(w)
    return out


def _fill_wrenches(m: ContactWrenches, rng, names, plate=""):
    """Random wrenches (len(names), 6) of ``names`` and, with a ``plate`` name, random
    plate shares (len(names), 6); both returned."""
    m.header.frame_id = "world"
    m.names = names
    values = rng.normal(size=(len(names), 6))
    m.wrenches = _wrench_list(values)
    m.force_plate = plate
    plate_values = rng.normal(size=(len(names) if plate else 0, 6))
    m.plate_wrenches = _wrench_list(plate_values)
    return values, plate_values


def _counting(reader: CdrReader) -> list[int]:
    calls = [0]
    parse = reader._parse

    def counted(data):
        calls[0] += 1
        parse(data)

    reader._parse = counted
    return calls


@pytest.mark.parametrize("frame", ["", "a", "abc", "base_link"])
def test_joint_state_reader_matches_deserialization(frame):
    rng = np.random.default_rng(1)
    reader = CdrReader(cdr.JOINT_STATE)
    parses = _counting(reader)
    # names of every length mod 4 (alignment), repeated (cached), changed, an empty field
    names_a = ["j", "jo", "joi", "join", "joint_5"]
    names_b = ["left_hip_pitch_joint", "x"]
    cases = ((names_a, None), (names_a, None), (names_b, None), (names_b, 0))
    for names, n_vel in cases:
        msg = _fill_joint_state(JointState(), rng, names, frame, n_vel)
        data = serialize_message(msg)
        got = reader.read(data)
        assert reader.strings["name"] == names
        assert read_stamp(data) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(got[field], getattr(msg, field))
    assert parses[0] == 3  # the repeated layout was not parsed again


def test_odometry_and_contact_wrenches_readers_match_deserialization():
    rng = np.random.default_rng(2)
    odom_reader, wrench_reader = CdrReader(cdr.ODOMETRY), CdrReader(cdr.CONTACT_WRENCHES)
    for frame, child in (("world", "pelvis"), ("w", "pel"), ("", "")):
        odom = Odometry()
        pose, twist = _fill_odometry(odom, rng, frame, child)
        got = odom_reader.read(serialize_message(odom))
        np.testing.assert_array_equal(got["pose"], pose)
        np.testing.assert_array_equal(got["twist"], twist)
    for names in (["left_ankle_roll_link", "pelvis", "hand"], ["a"], []):
        for plate in ("wall", "", "abc"):  # the plate's name of every length mod 4
            msg = ContactWrenches()
            values, plate_values = _fill_wrenches(msg, rng, names, plate)
            got = wrench_reader.read(serialize_message(msg))
            assert wrench_reader.strings["names"] == names
            np.testing.assert_array_equal(got["wrenches"].reshape(-1, 6), values)
            np.testing.assert_array_equal(got["plate_wrenches"].reshape(-1, 6), plate_values)


def test_robot_state_written_raw_reads_back_both_ways():
    rng = np.random.default_rng(3)
    names = ["a", "bb", "ccc", "dddd", "eeeee"]
    links = ["left_foot", "hand"]
    template = RobotState()
    template.header.frame_id = "world"
    _fill_joint_state(template.joint_state, rng, names)
    _fill_odometry(template.base, rng)
    _, plate_values = _fill_wrenches(template.contacts, rng, links, plate="wall")
    template.loop.delay_steps = 7

    def first(path):
        *parents, leaf = path.split(".")

        def setter(msg, value):
            for part in parents:
                msg = getattr(msg, part)
            if isinstance(leaf, str) and leaf.isdigit():
                msg[int(leaf)] = value
            else:
                setattr(msg, leaf, value)

        return setter

    def js_field(field):
        def setter(msg, value):
            getattr(msg.joint_state, field)[0] = value

        return setter

    def flat_wrenches(m):
        return [
            x
            for w in m.contacts.wrenches
            for x in (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
        ]

    raw = RawMessage(
        template,
        ("header.stamp", "joint_state.header.stamp", "base.header.stamp", "contacts.header.stamp"),
        {
            "position": (js_field("position"), lambda m: m.joint_state.position, 5),
            "pose": (
                first("base.pose.pose.position.x"),
                lambda m: [
                    m.base.pose.pose.position.x,
                    m.base.pose.pose.position.y,
                    m.base.pose.pose.position.z,
                    *(getattr(m.base.pose.pose.orientation, a) for a in "xyzw"),
                ],
                7,
            ),
            "wrenches": (
                lambda m, v: setattr(m.contacts.wrenches[0].force, "x", v),
                flat_wrenches,
                12,
            ),
        },
    )
    position, pose, wrenches = rng.normal(size=5), rng.normal(size=7), rng.normal(size=12)
    raw.views["position"][:] = position
    raw.views["pose"][:] = pose
    raw.views["wrenches"][:] = wrenches
    raw.set_stamp(42, 7)
    data = raw.data()
    msg = deserialize_message(data, RobotState)
    for h in (msg.header, msg.joint_state.header, msg.base.header, msg.contacts.header):
        assert (h.stamp.sec, h.stamp.nanosec) == (42, 7)
    np.testing.assert_array_equal(msg.joint_state.position, position)
    reader = CdrReader(cdr.ROBOT_STATE)
    got = reader.read(data)
    assert reader.strings == {"joint_state.name": names, "contacts.names": links}
    np.testing.assert_array_equal(got["joint_state.position"], position)
    np.testing.assert_array_equal(got["joint_state.velocity"], template.joint_state.velocity)
    np.testing.assert_array_equal(got["base.pose"], pose)
    np.testing.assert_array_equal(got["contacts.wrenches"], wrenches.reshape(2, 6))
    np.testing.assert_array_equal(got["contacts.plate_wrenches"], plate_values)
    # the loop status after it is read at its place
    assert got["loop.delay_steps"][0] == 7
    assert read_stamp(data) == (42, 7)


def test_truncated_or_big_endian_data_is_refused():
    data = serialize_message(_fill_joint_state(JointState(), np.random.default_rng(3), ["a", "b"]))
    with pytest.raises(ValueError, match="truncated"):
        CdrReader(cdr.JOINT_STATE).read(data[:-8])
    with pytest.raises(ValueError, match="little-endian"):
        CdrReader(cdr.JOINT_STATE).read(b"\x00\x00" + data[2:])
