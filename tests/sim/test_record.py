"""Recordings read back with the project's reader and with the libraries; the same seed gives the same file."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from irdp_data.frames import compose_poses
from irdp_data.ingest import ingest_file, select_streams
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers import open_recording
from irdp_data.store import DatasetWriter, open_dataset
from pipelines.sim.env import make_env
from pipelines.sim.record import TOPICS, episode_path, record_episode
from pipelines.sim.tasks import TASK_NAMES


@pytest.fixture(scope="module")
def envs():
    return {t: make_env(t, seed=0, image_size=(48, 48), camera_rate_hz=30) for t in TASK_NAMES}


@pytest.mark.parametrize("task", TASK_NAMES)
def test_episode_records_and_reads_back(tmp_path, envs, task):
    path = episode_path(tmp_path, task, 4, "mcap")
    summary = record_episode(envs[task], 4, path)
    assert summary.success and path.is_file()
    with open_recording(path) as rec:
        counts = {t.name: t.count for t in rec.topics}
        meta = rec.metadata["irdp_sim"]
        n_steps = round(summary.duration_s * 500)
        assert counts[TOPICS["wrench"]] == n_steps + 1 and counts[TOPICS["pose"]] == n_steps + 1
        assert counts[TOPICS["cmd"]] == round(summary.duration_s * 10)
        assert abs(counts[TOPICS["image"]] - summary.duration_s * 30) <= 1.5
        assert meta["task"] == task and meta["success"] == "true" and meta["seed"] == "4"
        assert json.loads(meta["params"]) == pytest.approx(summary.params)
        stamps = []
        for m in rec.messages([TOPICS["wrench"]]):
            stamps.append(m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec)
            assert m.log_t_ns - stamps[-1] == 2_000_000  # logged a little after the sensor stamp
            assert m.msg.header.frame_id == "tcp"
        assert np.all(np.diff(stamps) == 2_000_000)


@pytest.fixture(scope="module")
def hole_insert_2(envs, tmp_path_factory):
    """Seed 2 of hole_insert recorded in every format: fmt -> (path, summary) (read-only)."""
    tmp = tmp_path_factory.mktemp("hole_insert_2")
    out = {}
    for fmt in ("mcap", "ros2", "ros1"):
        path = episode_path(tmp, "hole_insert", 2, fmt)
        out[fmt] = path, record_episode(envs["hole_insert"], 2, path, fmt=fmt)
    return out


@pytest.mark.parametrize("fmt", ["ros2", "ros1"])
def test_bags_read_with_anyreader(hole_insert_2, fmt):
    path, summary = hole_insert_2[fmt]
    with AnyReader([path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics[TOPICS["image"]] == "sensor_msgs/msg/CompressedImage"
        assert topics[TOPICS["wrench"]] == "geometry_msgs/msg/WrenchStamped"
        conns = [c for c in reader.connections if c.topic == TOPICS["pose"]]
        zs = [reader.deserialize(raw, c.msgtype).pose.position.z for c, _, raw in reader.messages(connections=conns)]
    assert len(zs) == round(summary.duration_s * 500) + 1
    assert min(zs) < 0.02 < max(zs)  # the fingertip went down into the hole


def test_same_seed_same_messages(tmp_path, envs):
    a, b, c = (tmp_path / n for n in ("a.mcap", "b.mcap", "c.mcap"))
    record_episode(envs["switch_toggle"], 9, a)
    record_episode(envs["switch_toggle"], 9, b)
    record_episode(envs["switch_toggle"], 10, c)

    def messages(path):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            return [
                (
                    ch.topic,
                    msg.log_time,
                    (ros.header if hasattr(ros, "header") else ros.transforms[0].header).stamp.nanosec,
                )
                for _, ch, msg, ros in reader.iter_decoded_messages()
            ]

    def raw(path):
        with open(path, "rb") as f:
            return [
                (ch.topic, msg.log_time, msg.data) for _, ch, msg in make_reader(f).iter_messages(log_time_order=False)
            ]

    assert raw(a) == raw(b)
    assert raw(a) != raw(c)
    log_times = [t for _, t, _ in raw(a)]
    assert log_times == sorted(log_times)  # written in arrival order, like a real recorder
    assert len(messages(a)) > 1000  # the mcap library's ROS 2 decoder reads them too


# ------------------------------------------------------------------------------------------------
# /tf, /tf_static and the camera info: the frames and intrinsics a robot's recording carries


def _stamp(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def _read(path, fmt, topics):
    """{topic: [(msgtype, message)]} read with rosbags' AnyReader (bags) or mcap's own reader (.mcap)."""
    out = {t: [] for t in topics}
    if fmt == "mcap":
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, ch, _, ros in reader.iter_decoded_messages(topics=list(topics)):
                out[ch.topic].append((schema.name, ros))
        return out
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for c in conns:
            if fmt == "ros2":  # latched like tf2's static broadcaster, everything else volatile
                (qos,) = c.ext.offered_qos_profiles
                assert (qos.durability.name == "TRANSIENT_LOCAL") == (c.topic == "/tf_static"), c.topic
        for c, _, raw in reader.messages(connections=conns):
            out[c.topic].append((c.msgtype, reader.deserialize(raw, c.msgtype)))
    return out


def _pose(tr):
    t, q = tr.transform.translation, tr.transform.rotation
    return np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])


def _tf_tree(msgs):
    """child -> (parent, pos, quat) of every transform in the TFMessages."""
    return {tr.child_frame_id: (tr.header.frame_id, *_pose(tr)) for _, m in msgs for tr in m.transforms}


def _in_base(tree, frame):
    """frame in base through the tree; a transform given as (N,) poses gives (N,) poses."""
    pos, quat = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
    while frame != "base":
        parent, p, q = tree[frame]
        pos, quat = compose_poses(p, q, pos, quat)
        frame = parent
    return pos, quat


@pytest.mark.parametrize("fmt", ["mcap", "ros2", "ros1"])
def test_tf_and_camera_info_match_the_sim(envs, hole_insert_2, fmt):
    from pipelines.sim.scene import camera_matrix

    env = envs["hole_insert"]
    path = hole_insert_2[fmt][0]
    got = _read(path, fmt, [TOPICS[k] for k in ("tf", "tf_static", "camera_info", "image", "pose")])
    assert {mt for mt, _ in got[TOPICS["tf"]] + got[TOPICS["tf_static"]]} == {"tf2_msgs/msg/TFMessage"}
    assert {mt for mt, _ in got[TOPICS["camera_info"]]} == {"sensor_msgs/msg/CameraInfo"}
    assert len(got[TOPICS["tf_static"]]) == 1
    static = _tf_tree(got[TOPICS["tf_static"]])
    assert {c: v[0] for c, v in static.items()} == {"tcp": "flange", "ft_sensor": "tcp", "wrist_camera_optical": "tcp"}
    # The tool frames as the MuJoCo model places them, relative to the tcp body.
    model = env.model
    np.testing.assert_allclose(static["ft_sensor"][1], model.geom("sensor").pos, atol=1e-12)
    np.testing.assert_allclose(static["wrist_camera_optical"][1], model.camera("wrist").pos, atol=1e-12)
    r_cam = Rotation.from_quat(static["wrist_camera_optical"][2]).as_matrix()
    r_mj = Rotation.from_quat(np.roll(model.camera("wrist").quat, -1)).as_matrix()
    np.testing.assert_allclose(r_cam, r_mj @ np.diag([1.0, -1.0, -1.0]), atol=1e-12)  # optical: y down, z forward

    poses = {_stamp(m.header): (m.pose.position, m.pose.orientation) for _, m in got[TOPICS["pose"]]}
    tfs = got[TOPICS["tf"]]
    assert len(tfs) == len(poses)  # one TCP transform per pose sample, at the same stamps
    assert all(len(m.transforms) == 1 for _, m in tfs)
    trs = [m.transforms[0] for _, m in tfs]
    assert {(tr.header.frame_id, tr.child_frame_id) for tr in trs} == {("base", "flange")}
    flange_pos, flange_quat = (np.array(v) for v in zip(*map(_pose, trs)))  # every transform at once
    pos, quat = _in_base({**static, "flange": ("base", flange_pos, flange_quat)}, "tcp")
    want = [poses[_stamp(tr.header)] for tr in trs]
    np.testing.assert_allclose(pos, [[p.x, p.y, p.z] for p, _ in want], atol=1e-6)
    dots = np.sum(quat * np.array([[q.x, q.y, q.z, q.w] for _, q in want]), axis=1)
    np.testing.assert_allclose(np.abs(dots), 1.0, rtol=0, atol=1e-9)  # the same rotation (q or -q)

    infos, images = got[TOPICS["camera_info"]], got[TOPICS["image"]]
    assert [_stamp(m.header) for _, m in infos] == [_stamp(m.header) for _, m in images]
    w, h = env.image_size
    k_want = camera_matrix(float(model.camera("wrist").fovy[0]), (w, h))
    for _, m in infos[:3]:
        k, d, p = (m.K, m.D, m.P) if fmt == "ros1" else (m.k, m.d, m.p)
        assert (m.width, m.height, m.distortion_model) == (w, h, "plumb_bob")
        assert m.header.frame_id == "wrist_camera_optical" == images[0][1].header.frame_id
        np.testing.assert_allclose(np.reshape(k, (3, 3)), k_want, atol=1e-12)
        np.testing.assert_array_equal(d, np.zeros(5))
        np.testing.assert_allclose(np.reshape(p, (3, 4))[:, :3], k_want, atol=1e-12)


def test_camera_info_projects_like_mujoco_renders(tmp_path):
    """A marker in the world, projected with the recording's K and transforms, lands where MuJoCo draws it."""
    import mujoco

    size_wh = (320, 240)  # not square: fovy is vertical, fx = fy
    env = make_env("hole_insert", seed=0, image_size=size_wh, camera_rate_hz=30)
    path = episode_path(tmp_path, "hole_insert", 3, "mcap")
    record_episode(env, 3, path)
    got = _read(path, "mcap", [TOPICS["tf"], TOPICS["tf_static"], TOPICS["camera_info"], TOPICS["pose"]])
    (_, info), (_, first_tf), (_, first_pose) = (
        got[TOPICS["camera_info"]][0],
        got[TOPICS["tf"]][0],
        got[TOPICS["pose"]][0],
    )
    k = np.reshape(info.k, (3, 3))
    tree = {**_tf_tree(got[TOPICS["tf_static"]]), **_tf_tree([(None, first_tf)])}
    cam_pos, cam_quat = _in_base(tree, "wrist_camera_optical")

    r_cam = Rotation.from_quat(cam_quat)
    radius_m = 0.003
    for offset_cam in ([0.025, 0.015, 0.08], [-0.03, -0.02, 0.09]):
        marker = cam_pos + r_cam.apply(offset_cam)
        xml = env.task.build_xml(size_wh).replace(
            "</worldbody>",
            f'<geom name="marker" type="sphere" size="{radius_m}" pos="{" ".join(f"{v:.9f}" for v in marker)}" '
            'contype="0" conaffinity="0"/></worldbody>',
        )
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        p, q = first_pose.pose.position, first_pose.pose.orientation
        data.mocap_pos[0], data.mocap_quat[0] = (p.x, p.y, p.z), (q.w, q.x, q.y, q.z)
        mujoco.mj_forward(model, data)
        with mujoco.Renderer(model, height=size_wh[1], width=size_wh[0]) as renderer:
            renderer.enable_segmentation_rendering()
            renderer.update_scene(data, camera="wrist")
            seg = renderer.render()
        rows, cols = np.nonzero((seg[:, :, 0] == model.geom("marker").id) & (seg[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM))
        # Where K says the marker is: the pixel centres whose ray (K^-1 [u, v, 1]) passes through the sphere.
        u, v = np.meshgrid(np.arange(size_wh[0]), np.arange(size_wh[1]))
        rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(k).T
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        centre = np.asarray(offset_cam)
        miss_m = np.linalg.norm(centre - (rays @ centre)[..., None] * rays, axis=-1)
        want_rows, want_cols = np.nonzero(miss_m < radius_m)
        assert len(want_rows) > 80 and abs(len(rows) - len(want_rows)) < 0.1 * len(want_rows)  # all in view
        # Pixel centres at integer coordinates: cx = (w - 1) / 2 (w / 2 would be 0.5 px off here).
        np.testing.assert_allclose([cols.mean(), rows.mean()], [want_cols.mean(), want_rows.mean()], atol=0.1)


def test_ingest_defaults_and_pose_from_tf_agree(tmp_path, envs):
    """With no flags the ingest takes /tcp_pose (not /tf, not the camera info); the TCP composed from
    /tf (base -> flange) and /tf_static (flange -> tcp) gives the same dataset."""
    path = episode_path(tmp_path, "box_flip", 5, "ros2")
    record_episode(envs["box_flip"], 5, path, fmt="ros2")
    with open_recording(path) as rec:
        assert select_streams(rec, IngestConfig()).topics == {
            "camera": TOPICS["image"],
            "wrench": TOPICS["wrench"],
            "pose": TOPICS["pose"],
        }
    episodes = []
    for name, cfg in (("topic", IngestConfig()), ("tf", IngestConfig(pose_topic="/tf", pose_child_frame="tcp"))):
        with DatasetWriter(tmp_path / f"{name}.zarr") as w:
            report = ingest_file(path, w, cfg, progress=False)
        assert report.status == "ingested"
        episodes.append(open_dataset(tmp_path / f"{name}.zarr").episode(0))
    by_topic, by_tf = episodes
    assert set(by_topic) == set(by_tf)
    for key in by_topic:
        if key == "tcp_quat":  # the same rotation, q or -q
            dots = np.abs(np.sum(by_topic[key].astype(np.float64) * by_tf[key], axis=1))
            np.testing.assert_allclose(dots, 1.0, atol=1e-6)
        else:
            np.testing.assert_allclose(by_tf[key], by_topic[key], rtol=1e-5, atol=1e-6, err_msg=key)
