"""Recordings read back with the project's reader and with the libraries; the same seed gives the same file."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from irdp_data.readers import open_recording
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


@pytest.mark.parametrize("fmt", ["ros2", "ros1"])
def test_bags_read_with_anyreader(tmp_path, envs, fmt):
    path = episode_path(tmp_path, "hole_insert", 1, fmt)
    summary = record_episode(envs["hole_insert"], 1, path, fmt=fmt)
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
            return [(ch.topic, msg.log_time, ros.header.stamp.nanosec) for _, ch, msg, ros in reader.iter_decoded_messages()]

    def raw(path):
        with open(path, "rb") as f:
            return [(ch.topic, msg.log_time, msg.data) for _, ch, msg in make_reader(f).iter_messages(log_time_order=False)]

    assert raw(a) == raw(b)
    assert raw(a) != raw(c)
    log_times = [t for _, t, _ in raw(a)]
    assert log_times == sorted(log_times)  # written in arrival order, like a real recorder
    assert len(messages(a)) > 1000  # the mcap library's ROS 2 decoder reads them too
