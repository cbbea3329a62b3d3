"""`run.mcap` read by readers we did not write: Foxglove's `mcap` + `mcap-ros2-support` (which
decode with the bag's own schemas) and `rosbags` (which decodes with its own copy of the ROS 2
Humble definitions, so a wrong schema or layout on our side cannot pass both)."""

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from conftest import ROOT

CLASS_NAMES = ["plastic", "bio", "rov"]


def decoded(path: Path):
    """(topic, schema name, decoded message, log time) of every message, in file order."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            yield channel.topic, schema.name, msg, message.log_time


def by_topic(path: Path) -> dict:
    topics: dict = {}
    for topic, _, msg, _ in decoded(path):
        topics.setdefault(topic, []).append(msg)
    return topics


def rows(path: Path) -> list:
    return [
        [float(v) for v in line.split()]
        for line in path.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]


def stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def test_every_message_decodes_and_the_counts_are_run_json_s(sim_run):
    run = json.loads((sim_run / "run.json").read_text())
    counts: dict = {}
    for topic, _, _, _ in decoded(sim_run / "run.mcap"):
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == run["mcap"]["messages"]
    expected = {
        "/tf", "/uwnav/odometry", "/uwnav/slam/pose", "/uwnav/detections",
        "/uwnav/camera/image/compressed", "/uwnav/camera/camera_info",
        "/uwnav/map/points", "/uwnav/grid", "/uwnav/route",
    }
    assert set(counts) == expected
    with open(sim_run / "run.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(counts.values())
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        assert len(summary.chunk_indexes) >= 1


def test_odometry_is_the_fused_trajectory_with_its_covariance(sim_run):
    topics = by_topic(sim_run / "run.mcap")
    tum = rows(sim_run / "trajectory_fused.tum")
    covariance = rows(sim_run / "covariance_fused.txt")
    odometry = topics["/uwnav/odometry"]
    assert len(odometry) == len(tum) == len(covariance) > 100
    for msg, pose, cov in zip(odometry, tum, covariance):
        assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"
        assert stamp(msg.header) == pytest.approx(pose[0], abs=1e-9)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        assert [p.x, p.y, p.z, q.x, q.y, q.z, q.w] == pose[1:]
        assert list(msg.pose.covariance) == cov[1:]
        assert cov[0] == pose[0]
        # The twist is not estimated: the sensor_msgs mark for "no estimate".
        assert msg.twist.covariance[0] == -1.0
    # /tf carries the same pose as odom -> base_link, under an identity map -> odom.
    for tf, pose in zip(topics["/tf"], tum):
        frames = [(t.header.frame_id, t.child_frame_id) for t in tf.transforms]
        assert frames == [("map", "odom"), ("odom", "base_link"), ("base_link", "camera")]
        t = tf.transforms[1].transform
        assert [t.translation.x, t.translation.y, t.translation.z] == pose[1:4]
        assert tf.transforms[0].transform.rotation.w == 1.0


def test_slam_poses_are_the_raw_slam_trajectory(sim_run):
    poses = by_topic(sim_run / "run.mcap")["/uwnav/slam/pose"]
    tum = rows(sim_run / "trajectory_slam_map.tum")
    assert len(poses) == len(tum) > 100
    for msg, row in zip(poses, tum):
        assert msg.header.frame_id == "slam_map"
        p, q = msg.pose.position, msg.pose.orientation
        assert [stamp(msg.header), p.x, p.y, p.z, q.x, q.y, q.z, q.w] == pytest.approx(row, abs=1e-9)


def test_detections_are_detections_jsonl(sim_run):
    arrays = by_topic(sim_run / "run.mcap")["/uwnav/detections"]
    lines = [json.loads(l) for l in (sim_run / "detections.jsonl").read_text().splitlines()]
    assert len(arrays) == len(lines) > 100
    boxes = 0
    for msg, line in zip(arrays, lines):
        assert stamp(msg.header) == pytest.approx(line["stamp_s"], abs=1e-9)
        assert len(msg.detections) == len(line["detections"])
        for d, ours in zip(msg.detections, line["detections"]):
            b = ours["bbox"]
            hypothesis = d.results[0].hypothesis
            assert hypothesis.class_id == CLASS_NAMES[ours["class_id"]]
            assert hypothesis.score == pytest.approx(ours["score"], abs=1e-6)
            assert d.bbox.center.position.x == pytest.approx((b["x_min"] + b["x_max"]) / 2)
            assert d.bbox.center.position.y == pytest.approx((b["y_min"] + b["y_max"]) / 2)
            assert d.bbox.size_x == pytest.approx(b["x_max"] - b["x_min"])
            assert d.bbox.size_y == pytest.approx(b["y_max"] - b["y_min"])
            assert float(d.id.removeprefix("priority=")) == pytest.approx(ours["cleaning_priority"])
            boxes += 1
    assert boxes > 100


def test_the_last_cloud_is_map_ply_and_grids_are_whole(sim_run):
    topics = by_topic(sim_run / "run.mcap")
    text = (sim_run / "map.ply").read_text().splitlines()
    start = text.index("end_header") + 1
    vertices = [[float(v) for v in line.split()[:3]] for line in text[start:]]
    cloud = topics["/uwnav/map/points"][-1]
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "class", "priority"]
    assert cloud.width == len(vertices) > 100 and cloud.point_step == 20
    import struct

    for k, vertex in enumerate(vertices):
        x, y, z = struct.unpack_from("<3f", bytes(cloud.data), k * 20)
        assert [x, y, z] == pytest.approx(vertex, abs=1e-3)
    for grid in topics["/uwnav/grid"]:
        assert len(grid.data) == grid.info.width * grid.info.height > 0
        assert set(grid.data) <= {0, 100}
    route = json.loads((sim_run / "route.json").read_text())
    paths = topics["/uwnav/route"]
    assert len(paths) == len(route["plans"])
    last = route["last"]["waypoints"]
    ours = [v for p in paths[-1].poses for v in (p.pose.position.x, p.pose.position.y)]
    assert ours == pytest.approx([v for w in last for v in w["position_m"]])


def test_rosbags_reads_every_standard_message_with_its_own_definitions(sim_run):
    """rosbags' Humble store holds every type we write but vision_msgs: it decodes our bytes
    with its definitions, and our schema texts parse to the same fields as its own."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    checked = set()
    with open(sim_run / "run.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.name.startswith("vision_msgs/"):
                continue
            store.deserialize_cdr(message.data, schema.name)
            if schema.name not in checked:
                ours = get_types_from_msg(schema.data.decode(), schema.name)
                for name, (consts, fields) in ours.items():
                    theirs = store.fielddefs[name]
                    assert [f[0] for f in fields] == [f[0] for f in theirs[1]], name
                checked.add(schema.name)
    assert len(checked) == 8


def test_a_killed_run_leaves_a_bag_read_to_its_last_chunk(uwnav, tmp_path):
    out = tmp_path / "killed"
    process = subprocess.Popen(
        [uwnav, "run", "--sim", "2", "--duration", "120", "--lockstep", "--out", out],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    bag = out / "run.mcap"
    deadline = time.monotonic() + 300
    # Past the first few flushes (one a second), well before the end of the run.
    while time.monotonic() < deadline and (not bag.exists() or bag.stat().st_size < 400_000):
        time.sleep(0.2)
    time.sleep(1.5)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert bag.stat().st_size >= 400_000, "the run never wrote 400 kB of run.mcap"
    odometry = []
    ended = None
    with open(bag, "rb") as f:
        try:
            for schema, channel, message, msg in NonSeekingReader(
                f, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages(log_time_order=False):
                if channel.topic == "/uwnav/odometry":
                    odometry.append(msg)
        except Exception as e:  # the cut record after the last complete chunk
            ended = e
    # (File order: sorting by log time would read to the cut before yielding anything.)
    assert ended is not None, "a killed run's bag has no summary and ends mid-record"
    assert len(odometry) >= 10
    # Every odometry message read is a pose the streamed TUM file also holds.
    tum = {round(r[0], 6): r[1:] for r in rows(out / "trajectory_fused.tum")}
    matched = 0
    for msg in odometry:
        row = tum.get(round(stamp(msg.header), 6))
        if row is not None:
            p = msg.pose.pose.position
            assert [p.x, p.y, p.z] == row[:3]
            matched += 1
    assert matched >= min(len(odometry), len(tum)) - 10 and matched > 0
    assert not math.isnan(odometry[-1].pose.pose.position.x)
