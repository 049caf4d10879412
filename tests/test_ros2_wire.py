"""The rmw_zenoh wire layout (bridge/wire.py) against rmw_zenoh's design document and rosbags, and the
messages of bridge/convert.py through rosbags' CDR."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hysense.bridge import convert as cv
from hysense.bridge import wire

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_golden_strings_of_the_design_document() -> None:
    """docs/design.md of ros2/rmw_zenoh (2feea92b), "Topic and Service name mapping" and "Graph Cache",
    the demo_nodes_cpp talker and listener, rebuilt character for character."""
    assert wire.data_key(0, "/chatter", "std_msgs/msg/String") == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert wire.data_key(0, "/robot1/chatter", "std_msgs/msg/String") == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert wire.entity_token("MP", 2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "talker", "/chatter",
                             "std_msgs/msg/String", wire.Qos(depth=7)) == \
        ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
         f"{STRING_HASH}/::,7:,:,:,,")
    assert wire.entity_token("MS", 2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "listener", "/chatter",
                             "std_msgs/msg/String", wire.Qos(depth=10)) == \
        ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
         f"{STRING_HASH}/::,10:,:,:,,")
    assert wire.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"


def test_qos_omits_defaults_and_writes_the_rest() -> None:
    assert wire.Qos().keyexpr() == "::,:,:,:,,"
    q = wire.Qos(reliability=wire.BEST_EFFORT, durability=wire.TRANSIENT_LOCAL, history=wire.KEEP_ALL, depth=5,
                 deadline=(1, 500))
    assert q.keyexpr() == "2:1:2,5:1,500:,:,,"


@pytest.mark.parametrize("typename", sorted(wire.TYPE_HASHES))
def test_pinned_type_hashes_equal_rosbags(typename: str) -> None:
    assert wire.TYPE_HASHES[typename] == wire.typestore().hash_rihs01(typename)


def test_every_bridged_type_has_a_pinned_hash_and_a_dds_name() -> None:
    for typename in {**cv.TOPICS, **cv.INBOUND}.values():
        assert typename in wire.TYPE_HASHES
    assert wire.dds_type("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    with pytest.raises(ValueError):
        wire.type_hash("nav_msgs/msg/Path")


def test_attachment_is_33_bytes_little_endian_and_checked() -> None:
    gid = bytes(range(16))
    a = wire.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(a) == 33 == wire.ATTACHMENT_SIZE
    assert a[:8] == (7).to_bytes(8, "little") and a[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert a[16] == 16 and a[17:] == gid
    assert wire.parse_attachment(a) == (7, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError):
        wire.parse_attachment(a[:-1])
    with pytest.raises(ValueError):
        wire.parse_attachment(a[:16] + b"\x08" + a[17:])
    with pytest.raises(ValueError):
        wire.attachment(1, 0, b"short")


# XXH3-128 values printed by the reference implementation's command-line tool (xxhsum 0.8.1, Debian's
# ``xxhash`` package: ``printf %s TOKEN | xxhsum -H2``), which prints the canonical form: the high 64
# bits then the low 64 bits, big-endian.
_EMPTY_XXH128 = "99aa06d3014798d86001c324468d497f"  # also the empty input's vector of xxHash's sanity test
TALKER = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
          f"{STRING_HASH}/::,7:,:,:,,")  # 184 bytes: xxh3's 129..240-byte path
TALKER_XXH128 = "1c7d90177a6dd80cffd9dcea310f17ac"
LATCHED = ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/7/MP/%/%hysense_robots_long_namespace/hysense_bridge/"
           "%hysense%obstacles/visualization_msgs::msg::dds_::MarkerArray_/"
           "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf/:1:,1:,:,:,,")  # 246: the long path
LATCHED_XXH128 = "813528e5862cd69fcc0c005f8c0377c3"


def _gid_by_layout(canonical_hex: str) -> bytes:
    """rmw_zenoh_cpp's layout: memcpy of the low uint64 into bytes 0..7 and of the high uint64 into
    bytes 8..15, native order, i.e. little-endian on every machine ROS 2 runs on."""
    high, low = int(canonical_hex[:16], 16), int(canonical_hex[16:], 16)
    return low.to_bytes(8, "little") + high.to_bytes(8, "little")


def test_gid_is_rmw_zenoh_cpps_xxh3_128_of_the_token_low_half_first() -> None:
    """Golden pairs: tokens hashed by the reference xxhsum, laid out as rmw_zenoh_cpp's Entity does."""
    assert wire.gid_of("") == _gid_by_layout(_EMPTY_XXH128)
    assert wire.gid_of("") == bytes.fromhex("7f498d4624c30160d8984701d306aa99")
    assert wire.gid_of(TALKER) == _gid_by_layout(TALKER_XXH128)
    assert wire.gid_of(TALKER).hex() == "ac170f31eadcd9ff0cd86d7a17907d1c"
    assert wire.gid_of(LATCHED) == _gid_by_layout(LATCHED_XXH128)
    assert wire.entity_token("MP", 2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "talker", "/chatter",
                             "std_msgs/msg/String", wire.Qos(depth=7)) == TALKER
    assert wire.entity_token("MP", 0, "8b20917502ee955ac4476e0266340d5c", 0, 7, "hysense_bridge",
                             "/hysense/obstacles", "visualization_msgs/msg/MarkerArray",
                             wire.Qos(durability=wire.TRANSIENT_LOCAL, depth=1),
                             namespace="/hysense_robots_long_namespace") == LATCHED
    assert wire.gid_of(TALKER[:-1]) != wire.gid_of(TALKER)  # every character counts


def _roundtrip(msg: object, typename: str) -> object:
    data = wire.to_cdr(msg, typename)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR, little-endian
    return wire.from_cdr(data, typename)


def test_converted_messages_survive_cdr_field_by_field() -> None:
    o = _roundtrip(cv.odom(12.3, 2, (4.5, -1.25, 2.9), (0.75, -0.4)), cv.TOPICS[cv.ODOM])
    assert o.header.stamp.sec == 12 and o.header.stamp.nanosec == 300_000_000
    assert o.header.frame_id == "world" and o.child_frame_id == "robot2/base_link"
    assert (o.pose.pose.position.x, o.pose.pose.position.y) == (4.5, -1.25)
    assert math.isclose(cv.yaw_of(o.pose.pose.orientation), 2.9, abs_tol=1e-12)
    assert (o.twist.twist.linear.x, o.twist.twist.angular.z) == (0.75, -0.4)
    angles = -math.pi / 2 + (np.arange(16) + 0.5) * (math.pi / 16)
    ranges = np.linspace(1, 10, 16).astype(np.float32)
    s = _roundtrip(cv.scan(1.0, 0, angles, ranges, 10.0), cv.TOPICS[cv.SCAN])
    assert np.array_equal(s.ranges, ranges) and s.range_max == 10.0
    # LaserScan's angles are float32
    assert s.angle_min == np.float32(angles[0]) and s.angle_max == np.float32(angles[-1])
    assert math.isclose(s.angle_min + 15 * s.angle_increment, s.angle_max, abs_tol=1e-5)
    tf = _roundtrip(cv.tf(2.0, [(0, (1.0, 2.0, 0.5)), (3, (4.0, 5.0, -1.0))]), cv.TOPICS[cv.TF])
    assert [t.child_frame_id for t in tf.transforms] == ["robot0/base_link", "robot3/base_link"]
    assert tf.transforms[1].transform.translation.x == 4.0
    m = _roundtrip(cv.targets(3.0, [(5, [(0, 0), (1, 0), (1, 1)], [0.1, 0.85, 0.05], False)], ["a", "b", "c"]),
                   cv.TOPICS[cv.TARGETS])
    outline, text = m.markers
    assert outline.id == 10 and text.id == 11 and text.text == "T5 b 0.85"
    assert (round(outline.color.r * 255), round(outline.color.a, 2)) == (cv.CLASS_COLOURS[1][0], 0.85)
    assert len(outline.points) == 4  # closed
    assert _roundtrip(cv.clock(0.1), cv.TOPICS[cv.CLOCK]).clock.nanosec == 100_000_000
    assert _roundtrip(cv.event("robot 1 lost"), cv.TOPICS[cv.EVENTS]).data == "robot 1 lost"


def test_the_exports_fan_angles_are_the_worlds() -> None:
    from hysense.runtime.sections import WideCfg
    from hysense.world.sensors import fan_angles

    wide = WideCfg(fov=2.5, rays=11)
    ours = -wide.fov / 2 + (np.arange(wide.rays) + 0.5) * (wide.fov / wide.rays)  # bridge/mcap_export.py
    assert np.allclose(ours, fan_angles(wide), atol=0)


def test_agent_spec_is_checked() -> None:
    from hysense.bridge.launch import parse_agent_spec

    assert parse_agent_spec("ros2:1", 3) == 1
    for bad in ("ros2:3", "ros2:", "ros:1", "ros2:-1", "1"):
        with pytest.raises(ValueError):
            parse_agent_spec(bad, 3)


def test_bad_ros2_options_exit_2(tmp_path) -> None:
    from hysense.launch.cli import main
    from tests.launchkit import PAPER

    assert main(["run", PAPER, "--agent", "ros2:9"]) == 2
    assert main(["run", PAPER, "--agent", "ros:1"]) == 2
    assert main(["run", PAPER, "--ros2", "--ros-domain", "300"]) == 2
    assert main(["run", PAPER, "--ros2", "--ros2-rate", "-1"]) == 2
    assert main(["run", PAPER, "--secure", "--agent", "ros2:1"]) == 2
    assert main(["export", "mcap", str(tmp_path)]) == 2  # no run.rrd there
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main(["inspect", str(bad)]) == 2
