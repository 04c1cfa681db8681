"""`irdp-data export --format lerobot`: the LeRobot v3.0 layout, read back with pyarrow and PyAV."""

from __future__ import annotations

import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot_data import VIDEO_MEAN_ABS_TOLERANCE, data_table, episodes_table, frame_errors, info

from irdp_data.cli import main
from irdp_data.export.common import episode_task
from irdp_data.store import DatasetWriter, open_dataset

KEY = "observation.images.camera0"


@pytest.fixture(scope="module")
def labelled(sim_dataset, tmp_path_factory):
    """The simulator dataset with a task label on episode 0 only (episode 1 falls back to --task)."""
    src = open_dataset(sim_dataset)
    path = tmp_path_factory.mktemp("labelled") / "labelled.zarr"
    with DatasetWriter(path, root_attrs={k: src.attrs[k] for k in ("ingest_config", "stiffness_params")}) as w:
        for i in range(src.n_episodes):
            prov = {k: v for k, v in src.episode_info(i).items() if k != "n_steps"}
            if i == 0:
                prov["task"] = "insert the peg"
            else:
                prov.pop("task", None)  # the sim's own label (docs/dataset.md, "Labels") taken away
            with w.episode(prov) as ep:
                ep.append(src.episode(i))
    return path


@pytest.fixture(scope="module")
def exported(labelled, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "lr"
    argv = [
        "export",
        str(labelled),
        "--format",
        "lerobot",
        "--out",
        str(out),
        "--task",
        "fallback task",
        "--no-progress",
    ]
    assert main(argv) == 0
    return out


def test_layout_and_info(exported):
    for rel in [
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
        f"videos/{KEY}/chunk-000/file-000.mp4",
    ]:
        assert (exported / rel).is_file(), rel
    meta = info(exported)
    assert meta["codebase_version"] == "v3.0" and meta["fps"] == 10
    assert (meta["total_episodes"], meta["total_frames"], meta["total_tasks"]) == (2, 112, 2)
    assert meta["splits"] == {"train": "0:2"} and meta["chunks_size"] == 1000
    assert meta["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert meta["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    feats = meta["features"]
    assert feats[KEY]["dtype"] == "video" and feats[KEY]["shape"] == [48, 48, 3]
    assert feats[KEY]["info"]["video.codec"] == "h264" and feats[KEY]["info"]["video.fps"] == 10
    expected = {
        "observation.state": 7,
        "observation.wrench": 6,
        "observation.wrench_world": 6,
        "observation.stiffness": 1,
        "observation.virtual_target": 3,
        "action": 7,
    }
    for key, width in expected.items():
        assert feats[key]["dtype"] == "float32" and feats[key]["shape"] == [width] and len(feats[key]["names"]) == width
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert feats[key]["shape"] == [1]


def test_frames_equal_the_source(labelled, exported):
    src = open_dataset(labelled)
    n = src.n_steps
    d = data_table(exported)
    pose = np.concatenate([src.arrays["tcp_pos"][:n], src.arrays["tcp_quat"][:n]], axis=1)
    np.testing.assert_array_equal(d["observation.state"], pose)
    np.testing.assert_array_equal(d["observation.wrench"], src.arrays["wrench_tcp"][:n])
    np.testing.assert_array_equal(d["observation.wrench_world"], src.arrays["wrench_world"][:n])
    np.testing.assert_array_equal(d["observation.stiffness"], src.arrays["stiffness"][:n])
    np.testing.assert_array_equal(d["observation.virtual_target"], src.arrays["virtual_target"][:n])
    np.testing.assert_array_equal(d["index"], np.arange(n))
    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    assert tasks.column("task").to_pylist() == ["insert the peg", "fallback task"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas reads it indexed by task
    for i in range(src.n_episodes):
        sl = src.episode_slice(i)
        length = sl.stop - sl.start
        np.testing.assert_array_equal(d["episode_index"][sl], i)
        np.testing.assert_array_equal(d["task_index"][sl], i)
        np.testing.assert_array_equal(d["frame_index"][sl], np.arange(length))
        np.testing.assert_allclose(d["timestamp"][sl], np.arange(length) / 10, atol=1e-6)
        np.testing.assert_array_equal(d["action"][sl][:-1], pose[sl][1:])  # the next row's pose
        np.testing.assert_array_equal(d["action"][sl][-1], pose[sl][-1])


def test_episodes_table(labelled, exported):
    src = open_dataset(labelled)
    rows = episodes_table(exported)
    assert [r["episode_index"] for r in rows] == [0, 1]
    assert [r["tasks"] for r in rows] == [["insert the peg"], ["fallback task"]]
    for i, r in enumerate(rows):
        sl = src.episode_slice(i)
        assert (r["length"], r["dataset_from_index"], r["dataset_to_index"]) == (sl.stop - sl.start, sl.start, sl.stop)
        assert (r["data/chunk_index"], r["data/file_index"], r["meta/episodes/chunk_index"]) == (0, 0, 0)
        assert r[f"videos/{KEY}/from_timestamp"] == pytest.approx(sl.start / 10)
        assert r[f"videos/{KEY}/to_timestamp"] == pytest.approx(sl.stop / 10)
        assert r["irdp/start_time_s"] == src.arrays["timestamp"][sl.start]
        assert r["stats/observation.state/count"] == [sl.stop - sl.start]
        assert np.array(r[f"stats/{KEY}/mean"]).shape == (3, 1, 1)


def test_video_frames(labelled, exported):
    src = open_dataset(labelled)
    source = src.arrays["camera0_rgb"][: src.n_steps]
    with av.open(str(exported / f"videos/{KEY}/chunk-000/file-000.mp4")) as c:
        stream = c.streams.video[0]
        assert stream.codec_context.name == "h264" and (stream.width, stream.height) == (48, 48)
        frames = [(float(f.pts * stream.time_base), f.to_ndarray(format="rgb24")) for f in c.decode(stream)]
    times = np.array([t for t, _ in frames])
    decoded = np.stack([f for _, f in frames])
    assert len(frames) == len(source)
    np.testing.assert_allclose(times, np.arange(len(source)) / 10, atol=1e-9)  # frame k at k / fps
    errors = frame_errors(decoded, source)
    assert errors.max() < VIDEO_MEAN_ABS_TOLERANCE, errors.max()
    # one frame off is clearly further (measured 5.4 vs 3.1 levels; the scene moves slowly)
    assert frame_errors(decoded[1:], source[:-1]).mean() > 1.4 * errors.mean()


def test_stats(exported):
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    d = data_table(exported)
    for key in ("observation.state", "observation.wrench", "action"):
        np.testing.assert_allclose(stats[key]["min"], d[key].min(axis=0), rtol=1e-6)
        np.testing.assert_allclose(stats[key]["max"], d[key].max(axis=0), rtol=1e-6)
        np.testing.assert_allclose(stats[key]["mean"], d[key].astype(np.float64).mean(axis=0), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(
            stats[key]["q50"], np.median(d[key].astype(np.float64), axis=0), rtol=1e-6, atol=1e-9
        )
        assert stats[key]["count"] == [112]
    image = np.array(stats[KEY]["mean"])
    assert image.shape == (3, 1, 1) and 0.0 < image.min() and image.max() < 1.0


def test_fps_must_match_the_grid(labelled, tmp_path, capsys):
    out = tmp_path / "lr"
    assert (
        main(["export", str(labelled), "--format", "lerobot", "--out", str(out), "--fps", "30", "--no-progress"]) == 2
    )
    err = capsys.readouterr().err
    assert "--fps" in err and "10 Hz" in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".lr.*"))


def test_episode_task_reads_labels_then_task_then_fallback():
    assert episode_task({"labels": {"task": "a"}, "task": "b"}, "c") == "a"
    assert episode_task({"task": "b"}, "c") == "b"
    assert episode_task({"labels": {"success": True}}, "c") == "c"


# LeRobot 0.4.4 loads a v3.0 dataset's tables with these calls (lerobot/datasets/utils.py:
# load_nested_dataset, get_hf_features_from_features, load_tasks; lerobot_dataset.py:
# load_hf_dataset). LeRobotDataset itself cannot be imported on this machine: it needs
# torchvision, whose PyPI wheels are CUDA builds that do not load against the CPU torch here.
READ_LIKE_LEROBOT = """
import json, sys
from pathlib import Path
import datasets, pandas as pd, pyarrow.dataset as pa_ds
root, episode = Path(sys.argv[1]), int(sys.argv[2])
info = json.loads((root / 'meta/info.json').read_text())
feats = {}
for key, ft in info['features'].items():
    if ft['dtype'] == 'video':
        continue
    shape = tuple(ft['shape'])
    if shape == (1,):
        feats[key] = datasets.Value(dtype=ft['dtype'])
    else:
        feats[key] = datasets.Sequence(length=shape[0], feature=datasets.Value(dtype=ft['dtype']))
paths = [str(p) for p in sorted((root / 'data').glob('*/*.parquet'))]
data = datasets.Dataset.from_parquet(paths, filters=pa_ds.field('episode_index').isin([episode]),
                                     features=datasets.Features(feats))
eps = datasets.Dataset.from_parquet([str(p) for p in sorted((root / 'meta/episodes').glob('*/*.parquet'))])
eps = eps.select_columns([k for k in eps.features if not k.startswith('stats/')])
tasks = pd.read_parquet(root / 'meta/tasks.parquet')
row = eps[episode]
print(json.dumps({
    'rows': len(data), 'state0': data[0]['observation.state'], 'frame_index': [int(v) for v in data['frame_index']],
    'length': row['length'], 'from': row['dataset_from_index'], 'task': row['tasks'][0],
    'task_index': int(tasks.loc[row['tasks'][0]].task_index), 'tasks_index': list(tasks.index),
}))
"""


@pytest.mark.slow
def test_tables_load_with_lerobots_readers(labelled, exported, tmp_path):
    from venvs import cached_venv, run_in

    python = cached_venv("lerobot-tables", ["datasets>=4,<5", "pandas"])
    import os

    os.environ["HF_DATASETS_CACHE"] = str(tmp_path / "hf")  # inherited by the script
    got = json.loads(run_in(python, READ_LIKE_LEROBOT, str(exported), "1"))
    src = open_dataset(labelled)
    sl = src.episode_slice(1)
    assert got["rows"] == got["length"] == sl.stop - sl.start and got["from"] == sl.start
    assert got["frame_index"] == list(range(sl.stop - sl.start))
    pose0 = np.concatenate([src.arrays["tcp_pos"][sl.start], src.arrays["tcp_quat"][sl.start]])
    np.testing.assert_array_equal(np.float32(got["state0"]), pose0)
    assert got["task"] == "fallback task" and got["task_index"] == 1
    assert got["tasks_index"] == ["insert the peg", "fallback task"]


def test_image_stats_from_histograms_equal_numpy():
    from irdp_data.export.lerobot import _image_histogram, _image_stats

    frames = np.random.default_rng(0).integers(0, 256, (7, 5, 6, 3), dtype=np.uint8)
    frames[..., 2] //= 3  # channels differ
    stats = _image_stats(_image_histogram(frames))
    chw = np.moveaxis(frames / 255.0, -1, 1)
    for name, fn in {"min": np.min, "max": np.max, "mean": np.mean, "std": np.std}.items():
        np.testing.assert_allclose(stats[name], fn(chw, axis=(0, 2, 3), keepdims=True)[0], atol=1e-12, err_msg=name)
    for q in (0.01, 0.1, 0.5, 0.9, 0.99):
        expected = np.quantile(chw, q, axis=(0, 2, 3), keepdims=True)[0]
        np.testing.assert_allclose(stats[f"q{int(round(q * 100)):02d}"], expected, atol=1e-12)


def test_force_only_dataset_round_trips_without_video(sim_dataset, tmp_path):
    src = open_dataset(sim_dataset)
    force_only = tmp_path / "force.zarr"
    with DatasetWriter(
        force_only, root_attrs={"ingest_config": {**src.attrs["ingest_config"], "no_camera": True}}
    ) as w:
        for i in range(src.n_episodes):
            with w.episode({"source": f"ep{i}", "sha256": f"{i:064x}"}) as ep:
                ep.append(src.episode(i, keys=[k for k in src.keys if k != "camera0_rgb"]))
    out = tmp_path / "lr"
    assert main(["export", str(force_only), "--format", "lerobot", "--out", str(out), "--no-progress"]) == 0
    meta = info(out)
    assert meta["video_path"] is None and KEY not in meta["features"] and not (out / "videos").exists()
    back = tmp_path / "back.zarr"
    assert main(["import-lerobot", str(out), "--out", str(back), "--no-camera", "--no-progress"]) == 0
    got = open_dataset(back)
    assert got.keys == sorted(k for k in src.keys if k != "camera0_rgb")
    np.testing.assert_array_equal(got.arrays["wrench_tcp"][:], src.arrays["wrench_tcp"][: src.n_steps])
    # without --no-camera the import names the missing feature
    assert main(["import-lerobot", str(out), "--out", str(tmp_path / "x.zarr"), "--no-progress"]) == 2


def test_odd_frame_size_is_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / "odd.zarr"
    n = 4
    rows = {
        "timestamp": 1.7e9 + np.arange(n) / 10,
        "tcp_pos": np.zeros((n, 3), np.float32),
        "tcp_quat": np.tile(np.float32([0, 0, 0, 1]), (n, 1)),
        "wrench_tcp": np.zeros((n, 6), np.float32),
        "wrench_world": np.zeros((n, 6), np.float32),
        "stiffness": np.full(n, 1e4, np.float32),
        "virtual_target": np.zeros((n, 3), np.float32),
        "camera0_rgb": np.zeros((n, 5, 7, 3), np.uint8),
    }
    with DatasetWriter(path) as w, w.episode({"source": "odd", "sha256": "0" * 64}) as ep:
        ep.append(rows)
    out = tmp_path / "lr"
    assert main(["export", str(path), "--format", "lerobot", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "even" in err and "7x5" in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".lr.*"))
