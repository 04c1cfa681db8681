"""Recordings made by other people (../shared/real-recordings, read-only): read and described right.

The expected values were checked by hand against each file (rosbags' own listing, the README's
quirks). Skipped where the folder is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from irdp_data import messages as M
from irdp_data.images import decode_image
from irdp_data.inspect import describe
from irdp_data.readers import open_recording

ALL = [
    "dlo_fr3_calib_0108.bag",
    "dlo_fr3_calib_1309.bag",
    "pnpush_Al_block_Test_metal_1.bag",
    "pnpush_St_block_Test_st_1.bag",
    "pnpush_ft_test.bag",
    "tera_iiwa_2023-05-04-15-04-21.bag",
    "tera_iiwa_2024-10-18-18-14-36.bag",
    "tera_iiwa_forearm_r2.bag",
    "tiago_force_sensor.bag",
    "format_fixtures/test_bag_mcap",
    "format_fixtures/test_bag_sqlite3",
    "format_fixtures/lbx_franka_teach_json_mock.mcap",
]


@pytest.fixture(scope="module")
def described(real_recordings: Path) -> dict[str, dict]:
    return {name: describe(real_recordings / name) for name in ALL}


def test_every_recording_is_described_without_errors(described: dict[str, dict]) -> None:
    for name, desc in described.items():
        assert "error" not in desc, name
        assert "read_error" not in desc, name
        assert all("decode_errors" not in t for t in desc["topics"]), name
        assert desc["topics"], name


def _topics(desc: dict) -> dict[str, tuple[str, int, int]]:
    return {t["name"]: (t["msgtype"], t["count"], t["connections"]) for t in desc["topics"]}


def test_tera_forearm_pose_as_transform_with_out_of_order_stamps(described: dict[str, dict]) -> None:
    desc = described["tera_iiwa_forearm_r2.bag"]
    assert desc["format"] == "ros1" and desc["duration_s"] == pytest.approx(72.676, abs=1e-3)
    assert _topics(desc) == {
        "/cartesian_wrench_tool": ("geometry_msgs/msg/WrenchStamped", 11583, 1),
        "/tool_link_ee_pose": ("geometry_msgs/msg/TransformStamped", 11582, 1),
    }
    for t in desc["topics"]:
        assert t["stamps"] == "header" and t["backwards"] == 2563  # the README's ~2,500 non-increasing stamps
    assert desc["streams"]["ingest"]["--no-camera"]["topics"] == {
        "wrench": "/cartesian_wrench_tool",
        "pose": "/tool_link_ee_pose",
    }


def test_tiago_stamps_lag_log_time(described: dict[str, dict]) -> None:
    (ft,) = described["tiago_force_sensor.bag"]["topics"]
    assert (ft["name"], ft["count"], ft["frame_ids"]) == ("/wrist_right_ft", 576, ["wrist_right_ft_link"])
    assert ft["rate_hz"] == pytest.approx(50.0, abs=0.1)
    assert 120 < ft["log_minus_stamp_ms"]["median"] < 140  # README: wall-clock stamps ~130 ms before log time
    assert "no pose stream" in described["tiago_force_sensor.bag"]["streams"]["ingest"]["--no-camera"]["error"]


def test_pnpush_two_wrench_topics_and_multi_connection_tf(described: dict[str, dict]) -> None:
    desc = described["pnpush_Al_block_Test_metal_1.bag"]
    topics = _topics(desc)
    assert topics["/tf"] == ("tf2_msgs/msg/TFMessage", 1858, 5)
    assert topics["/netft_data"] == ("geometry_msgs/msg/WrenchStamped", 803, 1)
    assert topics["/robot2_CartesianLog"] == ("robot_comm/msg/robot_CartesianLog", 662, 1)  # custom type
    tip = next(t for t in desc["topics"] if t["name"] == "/tip_pose")
    assert tip["frame_ids"] == [""]  # README: empty frame_id
    assert desc["streams"]["candidates"]["wrench"] == ["/forcetorque", "/netft_data"]
    verdict = desc["streams"]["ingest"]["--no-camera"]
    assert not verdict["ok"] and "--wrench-topic" in verdict["error"]
    tf = next(t for t in desc["topics"] if t["name"] == "/tf")
    assert "link_6 -> link_ft" in tf["tf"]


def test_pnpush_ft_test_pose_only_through_tf(described: dict[str, dict]) -> None:
    desc = described["pnpush_ft_test.bag"]
    assert desc["streams"]["candidates"]["pose"] == ["/tf"]
    assert "--pose-child-frame" in desc["streams"]["ingest"]["--no-camera"]["error"]


def test_wrench_only_bags(described: dict[str, dict]) -> None:
    assert _topics(described["tera_iiwa_2024-10-18-18-14-36.bag"]) == {
        "/cartesian_wrench_tool_biased": ("geometry_msgs/msg/WrenchStamped", 8926, 1)
    }
    assert _topics(described["tera_iiwa_2023-05-04-15-04-21.bag"]) == {
        "/cartesian_wrench_tool": ("geometry_msgs/msg/WrenchStamped", 342, 1)
    }


def test_franka_state_custom_message_gives_wrench_and_pose(real_recordings: Path, described: dict[str, dict]) -> None:
    desc = described["dlo_fr3_calib_1309.bag"]
    cam = next(t for t in desc["topics"] if t["name"] == "/camera/color/image_raw/compressed")
    assert (cam["count"], cam["image"]) == (22, "rgb8; jpeg compressed bgr8 1920x1080")
    assert desc["streams"]["ingest"]["defaults"]["topics"] == {
        "camera": "/camera/color/image_raw/compressed",
        "wrench": "/franka_state_controller/franka_states",
        "pose": "/franka_state_controller/franka_states",
    }
    with open_recording(real_recordings / "dlo_fr3_calib_1309.bag") as rec:
        states = [m.msg for m in rec.messages(["/franka_state_controller/franka_states"])]
        frame = next(iter(rec.messages(["/camera/color/image_raw/compressed"])))
    assert len(states) == 22
    for s in states:
        pos, quat = M.pose7(s)
        assert np.all(np.isfinite(M.wrench6(s))) and np.linalg.norm(quat) == pytest.approx(1.0)
        assert 0.05 < np.linalg.norm(pos) < 1.2  # an FR3's reach, metres from its base
    rgb = decode_image(frame.msg)
    assert rgb.shape == (1080, 1920, 3) and rgb.std() > 5  # a real picture, not a blank


def test_ros2_format_fixtures_agree(described: dict[str, dict]) -> None:
    a, b = described["format_fixtures/test_bag_mcap"], described["format_fixtures/test_bag_sqlite3"]
    assert (a["format"], b["format"]) == ("ros2-mcap", "ros2-sqlite3")
    assert _topics(a) == _topics(b)
    assert len(a["topics"]) == 94 and a["messages"] == 188
    assert all(t["count"] == 2 and t["decodable"] for t in a["topics"])
    topics = _topics(a)
    assert topics["/test/geometry_msgs/wrench_stamped"][0] == "geometry_msgs/msg/WrenchStamped"
    assert topics["/test/tf2_msgs/tf_message"][0] == "tf2_msgs/msg/TFMessage"
    assert not a["streams"]["ingest"]["defaults"]["ok"]  # two camera topics there


def test_json_mock_mcap_listed_as_unsupported(described: dict[str, dict]) -> None:
    desc = described["format_fixtures/lbx_franka_teach_json_mock.mcap"]
    assert desc["format"] == "mcap" and len(desc["topics"]) == 7
    for t in desc["topics"]:
        assert t["encoding"] == "json" and not t["decodable"]
        assert t["problem"] == f"unsupported message encoding json on topic {t['name']}"
    assert set(desc["metadata"]) == {"recording_metadata", "robot_model", "final_metadata"}
    assert not desc["streams"]["ingest"]["--no-camera"]["ok"]


def test_real_files_are_left_untouched(real_recordings: Path, described: dict[str, dict]) -> None:
    # describe() ran on everything above; nothing may have been written beside the files
    names = sorted(p.name for p in real_recordings.rglob("*"))
    assert not [n for n in names if n.endswith((".json", ".partial")) or n.startswith(".")]


def _ingest(tmp_path: Path, rec: Path, flags: list[str], name: str = "ds.zarr") -> tuple[dict, dict]:
    from irdp_data.cli import main
    from irdp_data.store import open_dataset

    ds = tmp_path / name
    assert main(["ingest", str(rec), "--out", str(ds), "--no-progress", *flags]) == 0
    opened = open_dataset(ds)
    return opened.episode(0), opened.episode_info(0)


def test_franka_torques_are_the_robots_own_k_f_ext_hat_k(real_recordings: Path, tmp_path: Path) -> None:
    """O_F_ext_hat_K's torque is about the base origin; the stored wrench is K_F_ext_hat_K, at the TCP."""
    path = real_recordings / "dlo_fr3_calib_1309.bag"
    rows, info = _ingest(tmp_path, path, ["--image-size", "96x54"])
    with open_recording(path) as rec:
        states = [m.msg for m in rec.messages(["/franka_state_controller/franka_states"])]
    t = np.array([M.stamp_ns(s) for s in states]) * 1e-9
    k = np.array([np.asarray(s.K_F_ext_hat_K, np.float64) for s in states])
    want = np.stack([np.interp(rows["timestamp"], t, k[:, i]) for i in range(6)], axis=1)
    np.testing.assert_allclose(rows["wrench_tcp"], want, atol=2e-5)
    assert np.abs(want[:, 3:]).max() < 1.0  # the true size; O_F_ext_hat_K's torques reach 2.1 N m
    assert info["wrench"]["sensor_to_tcp"]["source"] == "none"  # EE_T_K is the identity here


def test_rest_force_is_warned_and_auto_bias_brings_it_under_f_min(real_recordings: Path, tmp_path: Path) -> None:
    path = real_recordings / "pnpush_St_block_Test_st_1.bag"
    flags = ["--no-camera", "--wrench-topic", "/netft_data", "--pose-topic", "/tip_pose"]
    _, raw = _ingest(tmp_path, path, flags, "raw.zarr")
    rest = raw["wrench"]["force_at_rest"]
    assert rest["force_n"] == pytest.approx(2.33, abs=0.01) and rest["rest_s"] >= 1.5
    assert any("force at rest 2.33 N" in w and "0.4 mm off" in w for w in raw["warnings"])
    # the sensor's frame is not the TCP's, and the pose stream cannot say where the TCP is
    assert raw["wrench"]["frame_id"] == "link_ft"
    assert any("'link_ft'" in w and "--sensor-offset" in w for w in raw["warnings"])
    _, fixed = _ingest(tmp_path, path, [*flags, "--wrench-bias", "auto"], "auto.zarr")
    assert fixed["wrench"]["force_at_rest"]["force_n"] < 0.1 < 0.5
    assert fixed["wrench"]["force_at_rest"]["uncorrected_force_n"] == pytest.approx(2.33, abs=0.01)
    assert fixed["wrench"]["bias_auto"]["seconds"] == pytest.approx(1.0)  # the first second of the still start
    assert not any("force at rest" in w for w in fixed["warnings"])


def test_inspect_and_info_report_the_force_at_rest(
    real_recordings: Path, described: dict[str, dict], tmp_path: Path
) -> None:
    from irdp_data.info import describe_dataset, format_summary
    from irdp_data.inspect import format_description

    rest = described["tera_iiwa_forearm_r2.bag"]["rest_force"]
    assert rest["force_n"] == pytest.approx(3.22, abs=0.01) and "exceeds f_min 0.5 N" in rest["warning"]
    assert "force at rest: 3.22 N" in format_description(described["tera_iiwa_forearm_r2.bag"])
    assert described["dlo_fr3_calib_1309.bag"]["rest_force"]["force_n"] == pytest.approx(2.98, abs=0.01)
    path = real_recordings / "pnpush_St_block_Test_st_1.bag"
    _ingest(tmp_path, path, ["--no-camera", "--wrench-topic", "/netft_data", "--pose-topic", "/tip_pose"])
    d = describe_dataset(tmp_path / "ds.zarr")
    (ep,) = d["episodes"]
    assert ep["rest_force"]["force_n"] == pytest.approx(2.33, abs=0.01) and ep["wrench_frame_id"] == "link_ft"
    assert "force at rest 2.33 N" in format_summary(d) and "0.4 mm off" in format_summary(d)


def test_calibrate_ft_refuses_one_orientation_and_fits_the_bias_with_a_known_weight(
    real_recordings: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """tera_iiwa_forearm_r2 stands still at one orientation for all its 72 s."""
    from irdp_data.cli import main
    from irdp_data.ft_file import read_ft_file

    path, out = str(real_recordings / "tera_iiwa_forearm_r2.bag"), tmp_path / "ft.yaml"
    assert main(["calibrate-ft", path, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 orientation(s)" in err and "need at least 3" in err and "--tool-mass" in err
    assert not out.exists()
    assert main(["calibrate-ft", path, "--tool-mass", "0", "--out", str(out)]) == 0
    assert "bias only" in capsys.readouterr().out
    assert read_ft_file(out)["ft_calibration"]["tool_mass_kg"] == 0.0
