"""The live topics of `uwnav run --publish`, received by a subscriber written with Eclipse's own
Zenoh package (`eclipse-zenoh`) and decoded by `rosbags`' CDR deserialiser with its copy of the
ROS 2 Humble definitions: neither is ours."""

import json
import socket
import subprocess
import threading

import pytest
import zenoh
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from conftest import ROOT
from test_mcap_out import by_topic



TOPICS = {
    "/tf": ("tf2_msgs", "TFMessage"),
    "/uwnav/odometry": ("nav_msgs", "Odometry"),
    "/uwnav/slam/pose": ("geometry_msgs", "PoseStamped"),
    "/uwnav/detections": ("vision_msgs", "Detection2DArray"),
    "/uwnav/camera/image/compressed": ("sensor_msgs", "CompressedImage"),
    "/uwnav/camera/camera_info": ("sensor_msgs", "CameraInfo"),
    "/uwnav/map/points": ("sensor_msgs", "PointCloud2"),
    "/uwnav/grid": ("nav_msgs", "OccupancyGrid"),
    "/uwnav/route": ("nav_msgs", "Path"),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def uwnav_has_zenoh(uwnav) -> bool:
    out = subprocess.run([uwnav, "serve", "--help"], capture_output=True, text=True)
    return out.returncode == 0


def test_a_zenoh_subscriber_receives_and_decodes_the_odometry(uwnav, tmp_path):
    if not uwnav_has_zenoh(uwnav):
        pytest.fail("this uwnav has no `serve` command: build it with --features zenoh")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    listen = zenoh.Config.from_json5(
        json.dumps({
            "mode": "peer",
            "listen": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        })
    )
    client = tmp_path / "client.json5"
    client.write_text(json.dumps({
        "mode": "peer",
        "listen": {"endpoints": []},
        "connect": {"endpoints": [endpoint], "timeout_ms": -1, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
    }))
    received = []
    lock = threading.Lock()

    def keep(sample):
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with lock:
            received.append((str(sample.key_expr), sample.payload.to_bytes(), attachment))

    tokens = set()

    def announced(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                tokens.add(str(sample.key_expr))

    out = tmp_path / "run"
    with zenoh.open(listen) as session:
        graph = session.liveliness().declare_subscriber("@ros2_lv/**", announced)
        subscriber = session.declare_subscriber("0/**", keep)
        subprocess.run(
            [uwnav, "run", "--sim", "1", "--duration", "20", "--lockstep", "--publish",
             "--zenoh-config", client, "--out", out],
            check=True, cwd=ROOT, stdout=subprocess.DEVNULL, timeout=600,
        )
        subscriber.undeclare()
        graph.undeclare()

    store = get_typestore(Stores.ROS2_HUMBLE)
    # rosbags' store has no vision_msgs: those come from the bag's own schema text (so for
    # them only the hashing, not the definition, is checked here; test_mcap_out checks those).
    with open(out / "run.mcap", "rb") as f:
        for schema in make_reader(f).get_summary().schemas.values():
            if schema.name.startswith("vision_msgs/"):
                store.register(get_types_from_msg(schema.data.decode(), schema.name))
    keys = {key for key, _, _ in received}
    # rmw_zenoh's layout, <domain>/<topic>/<pkg>::msg::dds_::<Type>_/<REP-2011 hash>, with the
    # hash rosbags computes from its own copy of each definition.
    expected = {
        f"0/{topic.strip('/')}/{pkg}::msg::dds_::{name}_/{store.hash_rihs01(f'{pkg}/msg/{name}')}"
        for topic, (pkg, name) in TOPICS.items()
    }
    assert keys == expected, sorted(keys ^ expected)
    odometry_key = next(k for k in keys if k.startswith("0/uwnav/odometry/"))
    odometry = [(payload, attachment) for key, payload, attachment in received if key == odometry_key]
    bag = by_topic(out / "run.mcap")["/uwnav/odometry"]
    # The session connects before the first message (timeout -1), so nothing is lost.
    assert len(odometry) == len(bag)

    sequence_numbers = []
    for (payload, attachment), logged in zip(odometry, bag):
        msg = store.deserialize_cdr(payload, "nav_msgs/msg/Odometry")
        assert msg.header.frame_id == logged.header.frame_id == "map"
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
            logged.header.stamp.sec, logged.header.stamp.nanosec)
        p, q = msg.pose.pose.position, logged.pose.pose.position
        assert (p.x, p.y, p.z) == (q.x, q.y, q.z)
        assert list(msg.pose.covariance) == list(logged.pose.covariance)
        # rmw_zenoh's attachment: sequence number, source time (ns), 16-byte publisher id.
        assert attachment is not None
        seq, source_ns, gid = zenoh.ext.z_deserialize(
            tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(attachment))
        assert len(gid) == 16 and source_ns > 0
        sequence_numbers.append(seq)
    assert sequence_numbers == list(range(1, len(odometry) + 1))

    # ROS 2's graph, as rmw_zenoh announces it: the node, and one publisher token per topic
    # whose type and hash are those of the topic's key expression.
    assert any(t.endswith("/NN/%/%/uwnav") for t in tokens), sorted(tokens)
    publishers = {t for t in tokens if "/MP/%/%/uwnav/" in t}
    assert len(publishers) == len(TOPICS), sorted(publishers)
    for key in keys:
        _, topic_and_type = key.split("/", 1)
        *topic, dds_type, type_hash = topic_and_type.split("/")
        mangled = "%" + "%".join(topic)
        assert any(f"/uwnav/{mangled}/{dds_type}/{type_hash}/::,10:,:,:,," in t for t in publishers), key
