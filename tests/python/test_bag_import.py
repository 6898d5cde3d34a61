"""`scancov import --bag`: ROS 2 bags written here with `rosbags` (SQLite3 and MCAP storage,
Humble message definitions) imported by the release binary, and the sequence it wrote checked
against what went into the bag: points (non-finite dropped), intensities, world_from_sensor poses
composed and interpolated as documented, times, and the errors for bad input."""

import bisect
import subprocess

import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from support import BINARY

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
T0 = 1_700_000_000 * 10**9          # ns
POSE_PERIOD = 50_000_000            # Odometry at 20 Hz, from T0
CLOUD_PERIOD = 100_000_000          # clouds at 10 Hz, 13 ms after a pose
CLOUD_OFFSET = 13_000_000
CLOUDS, POINTS = 5, 300
NAN_EVERY = 37
# base_link → lidar (/tf_static); map → odom for the /tf variant.
BASE_FROM_LIDAR = ([0.5, -0.1, 1.2], [0.0, 0.0871557, 0.0, 0.9961947])        # 10° pitch
MAP_FROM_ODOM = ([100.0, -20.0, 3.0], [0.0, 0.0, 0.3826834, 0.9238795])       # 45° yaw


# --- expected values: the same maths in numpy -------------------------------------------

def rot(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix(t, q):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot(np.asarray(q, float)), t
    return m


def slerp(q0, q1, s):
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    if q0 @ q1 < 0:
        q1 = -q1
    theta = np.arccos(np.clip(q0 @ q1, -1, 1))
    if theta < 1e-12:
        return q0
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def odom_pose(k):
    """world_from_base_link of pose sample k: driving and turning, with some roll."""
    t = k * POSE_PERIOD * 1e-9
    yaw, roll = 0.3 * t + 0.2 * t * t, 0.05 * np.sin(3 * t)
    # q = q_yaw * q_roll
    qy = np.array([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
    qr = np.array([np.sin(roll / 2), 0, 0, np.cos(roll / 2)])
    x1, y1, z1, w1 = qy
    x2, y2, z2, w2 = qr
    q = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                  w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
    return [3.0 + 5.0 * t, -1.0 + 2.0 * t * t, 0.1 * t], q


def interpolated(stamps, poses, t):
    """world_from_child at t: linear translation, slerp, from the bracketing (or end) pair."""
    i = min(max(bisect.bisect_right(stamps, t), 1), len(stamps) - 1)
    (p0, q0), (p1, q1) = poses[i - 1], poses[i]
    s = (t - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
    return matrix(np.asarray(p0) + s * (np.asarray(p1) - np.asarray(p0)), slerp(q0, q1, s))


def cloud_points(k):
    """Cloud k's points (x y z intensity), every NAN_EVERY-th with a NaN x."""
    rng = np.random.default_rng(k)
    xyz = rng.uniform(-20, 20, (POINTS, 3)).astype(np.float32)
    xyz[::NAN_EVERY, 0] = np.nan
    intensity = rng.uniform(0, 255, POINTS).astype(np.float32)
    return xyz, intensity


# --- writing bags -----------------------------------------------------------------------

def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns, frame):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def point_cloud(k, ns, big_endian=False, with_z=True):
    """x y z f32 at 0 4 8, 4 bytes padding, intensity f32 at 16, ring u16 at 20; 24 bytes."""
    xyz, intensity = cloud_points(k)
    rec = np.dtype({"names": ["x", "y", "z", "intensity", "ring"],
                    "formats": ["f4", "f4", "f4", "f4", "u2"],
                    "offsets": [0, 4, 8, 16, 20], "itemsize": 24})
    data = np.zeros(POINTS, rec)
    data["x"], data["y"], data["z"] = xyz.T
    data["intensity"], data["ring"] = intensity, np.arange(POINTS) % 16
    if big_endian:
        data = data.astype(rec.newbyteorder(">"))
    pf = T["sensor_msgs/msg/PointField"]
    fields = [pf(name="x", offset=0, datatype=7, count=1),
              pf(name="y", offset=4, datatype=7, count=1),
              pf(name="intensity", offset=16, datatype=7, count=1),
              pf(name="ring", offset=20, datatype=4, count=1)]
    if with_z:
        fields.insert(2, pf(name="z", offset=8, datatype=7, count=1))
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(ns, "lidar"), height=1, width=POINTS, fields=fields,
        is_bigendian=big_endian, point_step=24, row_step=24 * POINTS,
        data=np.frombuffer(data.tobytes(), np.uint8), is_dense=False)


def transform(ns, parent, child, t, q):
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def pose_msg(t, q):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


def odometry(ns, t, q):
    cov = np.zeros(36)
    return T["nav_msgs/msg/Odometry"](
        header=header(ns, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(t, q), covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0)),
            covariance=cov))


def write_bag(path, storage="sqlite3", poses="odom", pose_count=11, big_endian=False,
              with_z=True, tf_static=True, big_endian_cdr=False):
    """Clouds on /points; poses on /odom (Odometry), /pose (PoseStamped) or /tf."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgs = []  # (ns, topic, type, message)
    for k in range(CLOUDS):
        ns = T0 + CLOUD_OFFSET + k * CLOUD_PERIOD
        msgs.append((ns, "/points", "sensor_msgs/msg/PointCloud2",
                     point_cloud(k, ns, big_endian, with_z)))
    for k in range(pose_count):
        ns, (t, q) = T0 + k * POSE_PERIOD, odom_pose(k)
        if poses == "odom":
            msgs.append((ns, "/odom", "nav_msgs/msg/Odometry", odometry(ns, t, q)))
        elif poses == "pose":
            msgs.append((ns, "/pose", "geometry_msgs/msg/PoseStamped",
                         T["geometry_msgs/msg/PoseStamped"](header=header(ns, "odom"),
                                                            pose=pose_msg(t, q))))
        else:
            msgs.append((ns, "/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](
                transforms=[transform(ns, "odom", "base_link", t, q)])))
    if tf_static:
        statics = [transform(T0, "base_link", "lidar", *BASE_FROM_LIDAR),
                   transform(T0, "map", "odom", *MAP_FROM_ODOM)]
        msgs.append((T0, "/tf_static", "tf2_msgs/msg/TFMessage",
                     T["tf2_msgs/msg/TFMessage"](transforms=statics)))
    msgs.sort(key=lambda m: m[0])
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for ns, topic, typename, msg in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typename, typestore=TS)
            # Clouds in big-endian CDR (encapsulation 00 00) on request.
            little = not (big_endian_cdr and topic == "/points")
            writer.write(conns[topic], ns,
                         bytes(TS.serialize_cdr(msg, typename, little_endian=little)))
    return path


def write_compressed_mcap(path):
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    conns = {}
    ns = T0 + CLOUD_OFFSET
    for topic, typename, msg in [
            ("/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](
                transforms=[transform(T0, "base_link", "lidar", *BASE_FROM_LIDAR)])),
            ("/odom", "nav_msgs/msg/Odometry", odometry(T0, *odom_pose(0))),
            ("/points", "sensor_msgs/msg/PointCloud2", point_cloud(0, ns)),
            ("/odom", "nav_msgs/msg/Odometry", odometry(T0 + POSE_PERIOD, *odom_pose(1)))]:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, typename, typestore=TS)
        writer.write(conns[topic], ns, bytes(TS.serialize_cdr(msg, typename)))
    writer.close()
    return path


# --- running the import -------------------------------------------------------------------

def run_import(bag, out, *args, points="/points"):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (make test builds it first)")
    return subprocess.run([str(BINARY), "import", "--bag", str(bag), "--points-topic", points,
                           "--out", str(out), *args], capture_output=True, text=True, timeout=60)


def imported(bag, out, *args):
    r = run_import(bag, out, *args)
    assert r.returncode == 0, r.stderr
    bins = sorted((out / "velodyne").glob("*.bin"))
    scans = [np.fromfile(b, np.float32).reshape(-1, 4) for b in bins]
    poses = np.loadtxt(out / "poses.txt", ndmin=2).reshape(-1, 3, 4)
    times = np.loadtxt(out / "times.txt", ndmin=1)
    return scans, poses, times, r.stderr


def expected_poses(world_from_odom=np.eye(4), clouds=range(CLOUDS), pose_count=11):
    stamps = [T0 + k * POSE_PERIOD for k in range(pose_count)]
    samples = [odom_pose(k) for k in range(pose_count)]
    base_from_lidar = matrix(*BASE_FROM_LIDAR)
    return [(world_from_odom @ interpolated(stamps, samples, T0 + CLOUD_OFFSET + k * CLOUD_PERIOD)
             @ base_from_lidar)[:3] for k in clouds]


def check_sequence(scans, poses, times, expected):
    assert len(scans) == len(expected) == len(poses) == len(times)
    for k, scan in enumerate(scans):
        xyz, intensity = cloud_points(k)
        keep = np.isfinite(xyz).all(axis=1)
        assert len(scan) == keep.sum() == POINTS - len(range(0, POINTS, NAN_EVERY))
        np.testing.assert_array_equal(scan[:, :3], xyz[keep])
        np.testing.assert_array_equal(scan[:, 3], intensity[keep])
    np.testing.assert_allclose(poses, np.array(expected), atol=1e-6, rtol=0)
    np.testing.assert_allclose(times, [k * CLOUD_PERIOD * 1e-9 for k in range(len(times))],
                               atol=1e-9, rtol=0)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_odometry_composed_with_tf_static(tmp_path, storage):
    bag = write_bag(tmp_path / "bag", storage)
    scans, poses, times, log = imported(bag, tmp_path / "seq", "--pose-topic", "/odom")
    check_sequence(scans, poses, times, expected_poses())
    assert f"wrote {CLOUDS} scans" in log and "`lidar` in `odom`" in log, log
    assert "1700000000.013000000" in log, log
    assert not list(tmp_path.glob(".seq*")), "the staging directory is left behind"


def test_tf_tree_from_map(tmp_path):
    bag = write_bag(tmp_path / "bag", "mcap", poses="tf")
    scans, poses, times, log = imported(bag, tmp_path / "seq", "--tf", "map")
    check_sequence(scans, poses, times, expected_poses(matrix(*MAP_FROM_ODOM)))
    assert "`lidar` in `map`" in log, log


def test_pose_stamped_with_pose_child(tmp_path):
    bag = write_bag(tmp_path / "bag", poses="pose")
    scans, poses, times, _ = imported(bag, tmp_path / "seq", "--pose-topic", "/pose",
                                      "--pose-child", "base_link")
    check_sequence(scans, poses, times, expected_poses())
    r = run_import(bag, tmp_path / "seq2", "--pose-topic", "/pose")
    assert r.returncode != 0 and "--pose-child" in r.stderr, r.stderr


def test_extrinsic_file_replaces_tf_static(tmp_path):
    bag = write_bag(tmp_path / "bag", tf_static=False)
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom")
    assert r.returncode != 0, r.stderr
    assert "`base_link`" in r.stderr and "`lidar`" in r.stderr and "--extrinsic" in r.stderr
    extrinsic = tmp_path / "base_from_lidar.txt"
    np.savetxt(extrinsic, matrix(*BASE_FROM_LIDAR)[:3].reshape(1, 12), fmt="%.17g")
    scans, poses, times, _ = imported(bag, tmp_path / "seq", "--pose-topic", "/odom",
                                      "--extrinsic", str(extrinsic))
    check_sequence(scans, poses, times, expected_poses())


@pytest.mark.parametrize("data_big, cdr_big", [(True, False), (False, True), (True, True)])
def test_big_endian_clouds_decode_the_same(tmp_path, data_big, cdr_big):
    """is_bigendian point data and the message's CDR endianness are independent."""
    bag = write_bag(tmp_path / "bag", "mcap", big_endian=data_big, big_endian_cdr=cdr_big)
    scans, poses, times, _ = imported(bag, tmp_path / "seq", "--pose-topic", "/odom")
    check_sequence(scans, poses, times, expected_poses())


def test_zstd_compressed_mcap(tmp_path):
    bag = write_compressed_mcap(tmp_path / "bag")
    scans, poses, times, _ = imported(bag, tmp_path / "seq", "--pose-topic", "/odom")
    check_sequence(scans, poses, times, expected_poses(clouds=[0], pose_count=2))


def test_extrapolation_beyond_50_ms_is_refused_or_skipped(tmp_path):
    # Poses up to T0 + 0.35 s: cloud 3 (0.313 s) interpolates; cloud 4 (0.413 s) is 63 ms past.
    bag = write_bag(tmp_path / "bag", pose_count=8)
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom")
    assert r.returncode != 0
    assert "cloud 4" in r.stderr and "0.063 s outside" in r.stderr, r.stderr
    assert "--skip-unposed" in r.stderr and not (tmp_path / "seq").exists()
    scans, poses, times, log = imported(bag, tmp_path / "seq", "--pose-topic", "/odom",
                                        "--skip-unposed")
    check_sequence(scans, poses, times, expected_poses(clouds=range(4), pose_count=8))
    assert "skipped 1 clouds" in log, log
    # 13 ms past the last pose is extrapolated (from the last two poses), not refused.
    bag = write_bag(tmp_path / "bag2", pose_count=7)
    scans, poses, times, _ = imported(bag, tmp_path / "seq2", "--pose-topic", "/odom",
                                      "--skip-unposed")
    check_sequence(scans, poses, times, expected_poses(clouds=range(4), pose_count=7))


def test_unknown_topic_lists_the_topics(tmp_path):
    bag = write_bag(tmp_path / "bag", "mcap")
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom", points="/velodyne_points")
    assert r.returncode != 0
    assert "no topic `/velodyne_points`" in r.stderr, r.stderr
    for listed in ["/points (sensor_msgs/msg/PointCloud2, 5 messages)",
                   "/odom (nav_msgs/msg/Odometry, 11 messages)", "/tf_static"]:
        assert listed in r.stderr, r.stderr
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/points")
    assert "is sensor_msgs/msg/PointCloud2, not nav_msgs/msg/Odometry or" in r.stderr, r.stderr


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_bag_is_refused(tmp_path, storage):
    bag = write_bag(tmp_path / "bag", storage)
    (data,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    data.write_bytes(data.read_bytes()[: data.stat().st_size * 2 // 3])
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom")
    assert r.returncode != 0
    assert data.name in r.stderr and "truncated" in r.stderr, r.stderr
    assert "panicked" not in r.stderr and not (tmp_path / "seq").exists()


def test_cloud_without_z_names_the_missing_field(tmp_path):
    bag = write_bag(tmp_path / "bag", with_z=False)
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom")
    assert r.returncode != 0
    assert "/points cloud 0" in r.stderr and "no `z`" in r.stderr, r.stderr
    assert "x, y, intensity, ring" in r.stderr and not (tmp_path / "seq").exists()


def test_refuses_a_non_empty_output(tmp_path):
    bag = write_bag(tmp_path / "bag", "mcap")
    (tmp_path / "seq").mkdir()
    (tmp_path / "seq" / "keep.txt").write_text("mine")
    r = run_import(bag, tmp_path / "seq", "--pose-topic", "/odom")
    assert r.returncode != 0 and "not empty" in r.stderr, r.stderr
    assert (tmp_path / "seq" / "keep.txt").read_text() == "mine"
