"""`uwnav run --mcap` on a ROS 2 bag that `rosbags` wrote (with its own ROS 2 Humble message
definitions) from a simulated EuRoC-layout sequence: the same mission as `--euroc` on that
folder, so the fused RMSE must agree."""

import json
import os
import subprocess
from pathlib import Path

import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from conftest import ROOT

# The hydrostatics `[mcap_input.water]` assumes by default: sea water, standard atmosphere.
DENSITY, SURFACE_PA, G = 1025.0, 101_325.0, 9.80665


def csv(path: Path) -> list:
    return [
        [float(v) for v in line.split(",")]
        for line in path.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]


@pytest.fixture(scope="module")
def uwnav_eval(uwnav) -> Path:
    path = Path(os.environ.get("UWNAV_EVAL_BIN", uwnav.parent / "uwnav-eval"))
    if not path.is_file():
        pytest.fail(f"{path} is missing: cargo build -p uw-cli --bin uwnav-eval")
    return path


@pytest.fixture(scope="module")
def sequence(uwnav_eval, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seq")
    subprocess.run(
        [uwnav_eval, "sim", "--seed", "1", "--preset", "current", "--duration", "20", "--out", out],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        timeout=600,
    )
    return out


def write_bag(seq: Path, bag_dir: Path) -> Path:
    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    Header, Time = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
    Vector3, Quaternion = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]
    import numpy as np

    def header(ns: int, frame: str):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    sim = json.loads((seq / "sim.json").read_text())
    k = sim["intrinsics"]
    mav = seq / "mav0"
    messages = []  # (ns, topic, type, message)
    for ns, name in (
        line.split(",") for line in (mav / "cam0/data.csv").read_text().splitlines()[1:]
    ):
        png = (mav / "cam0/data" / name.strip()).read_bytes()
        image = t["sensor_msgs/msg/CompressedImage"](
            header=header(int(ns), "camera"), format="png", data=np.frombuffer(png, np.uint8)
        )
        messages.append((int(ns), "/camera/image_raw", "sensor_msgs/msg/CompressedImage", image))
    fx, fy, cx, cy = k["fx"], k["fy"], k["cx"], k["cy"]
    info = t["sensor_msgs/msg/CameraInfo"](
        header=header(0, "camera"), height=k["height_px"], width=k["width_px"],
        distortion_model="plumb_bob", d=np.zeros(5),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).ravel(),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    messages.append((0, "/camera/camera_info", "sensor_msgs/msg/CameraInfo", info))
    pose = sim["body_from_camera"]
    qx, qy, qz, qw = pose["rotation"]  # nalgebra's order: i, j, k, w
    tx, ty, tz = pose["translation"]
    static = t["tf2_msgs/msg/TFMessage"](transforms=[t["geometry_msgs/msg/TransformStamped"](
        header=header(0, "base_link"), child_frame_id="camera",
        transform=t["geometry_msgs/msg/Transform"](
            translation=Vector3(x=tx, y=ty, z=tz), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)
        ),
    )])
    messages.append((0, "/tf_static", "tf2_msgs/msg/TFMessage", static))
    unknown = np.zeros(9)
    for ns, wx, wy, wz, ax, ay, az in csv(mav / "imu0/data.csv"):
        imu = t["sensor_msgs/msg/Imu"](
            header=header(int(ns), "base_link"), orientation=Quaternion(x=0, y=0, z=0, w=1),
            orientation_covariance=np.array([-1.0] + [0.0] * 8),
            angular_velocity=Vector3(x=wx, y=wy, z=wz), angular_velocity_covariance=unknown,
            linear_acceleration=Vector3(x=ax, y=ay, z=az),
            linear_acceleration_covariance=unknown,
        )
        messages.append((int(ns), "/imu/data", "sensor_msgs/msg/Imu", imu))
    pascal_per_m = DENSITY * G
    for ns, depth, sigma in csv(mav / "depth0/data.csv"):
        pressure = t["sensor_msgs/msg/FluidPressure"](
            header=header(int(ns), "base_link"),
            fluid_pressure=SURFACE_PA + depth * pascal_per_m,
            variance=(sigma * pascal_per_m) ** 2,
        )
        messages.append((int(ns), "/depth", "sensor_msgs/msg/FluidPressure", pressure))
    for ns, vx, vy, vz, sigma, lock in csv(mav / "dvl0/data.csv"):
        covariance = np.diag([sigma**2] * 3 + [0.0] * 3).ravel()
        if lock == 0:
            covariance[0] = -1.0
        dvl = t["geometry_msgs/msg/TwistWithCovarianceStamped"](
            header=header(int(ns), "base_link"),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](
                    linear=Vector3(x=vx, y=vy, z=vz), angular=Vector3(x=0, y=0, z=0)
                ),
                covariance=covariance,
            ),
        )
        messages.append((int(ns), "/dvl/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", dvl))
    for ns, fx_n, fy_n, fz_n in csv(mav / "thrust0/data.csv"):
        wrench = t["geometry_msgs/msg/WrenchStamped"](
            header=header(int(ns), "base_link"),
            wrench=t["geometry_msgs/msg/Wrench"](
                force=Vector3(x=fx_n, y=fy_n, z=fz_n), torque=Vector3(x=0, y=0, z=0)
            ),
        )
        messages.append((int(ns), "/thrust", "geometry_msgs/msg/WrenchStamped", wrench))
    for row in csv(mav / "state_groundtruth_estimate0/data.csv"):
        ns, px, py, pz, qw, qx, qy, qz = row[:8]
        truth = t["geometry_msgs/msg/PoseStamped"](
            header=header(int(ns), "map"),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
                orientation=Quaternion(x=qx, y=qy, z=qz, w=qw),
            ),
        )
        messages.append((int(ns), "/ground_truth/pose", "geometry_msgs/msg/PoseStamped", truth))
    messages.sort(key=lambda m: m[0])
    with Writer(bag_dir, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for ns, topic, msgtype, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], ns, store.serialize_cdr(message, msgtype))
    (bag,) = bag_dir.glob("*.mcap")
    return bag


def run(uwnav, out: Path, *source) -> dict:
    subprocess.run(
        [uwnav, "run", *source, "--lockstep", "--out", out, "--force"],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        timeout=600,
    )
    return json.loads((out / "run.json").read_text())


def test_a_rosbags_bag_runs_as_its_euroc_folder(uwnav, sequence, tmp_path):
    bag = write_bag(sequence, tmp_path / "bag")
    from_bag = run(uwnav, tmp_path / "run-bag", "--mcap", bag)
    from_euroc = run(uwnav, tmp_path / "run-euroc", "--euroc", sequence)
    assert from_bag["counts"]["frames"] == from_euroc["counts"]["frames"] == 201
    assert from_bag["counts"]["measurements"] == from_euroc["counts"]["measurements"]
    rmse_bag, rmse_euroc = (r["metrics"]["fused_rmse_m"] for r in (from_bag, from_euroc))
    assert rmse_euroc < 0.5
    assert rmse_bag == pytest.approx(rmse_euroc, rel=0.01)
    assert not [n for n in from_bag["notes"] if "truncated" in n or "skipped" in n]


def test_a_cut_bag_runs_on_what_was_read(uwnav, sequence, tmp_path):
    bag = write_bag(sequence, tmp_path / "bag")
    cut = tmp_path / "cut.mcap"
    data = bag.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    result = run(uwnav, tmp_path / "run-cut", "--mcap", cut)
    assert any(n.startswith("bag truncated") for n in result["notes"]), result["notes"]
    assert 0 < result["counts"]["frames"] < 201
