"""The ingest's speed measures keep its results.

- MCAP chunks read and inflated ahead on a side thread: the same batches, at most a bounded
  number of chunks ahead, the thread gone when the caller stops, a damaged chunk reported after
  the good ones before it;
- `irdp-data ingest` imports only its own subcommand; the first input's sha256 is hashed
  before the pipeline's modules load, and is the one stored; the command line runs without
  OpenBLAS worker threads;
- scaled JPEG decoding (the default for a new dataset, `--no-jpeg-scaled-decode` off): the
  size read from the JPEG header, the scale chosen, pixels within a few grey levels of a full
  decode + resize on textured frames, every other array equal, stored in the dataset's config,
  followed by later ingests (also by --jobs workers), refused when asked against the dataset,
  off for a dataset from before the option, and replayed live bit for bit.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from irdp_data.cli import main
from irdp_data.errors import CorruptRecordingError, DatasetError
from irdp_data.images import decode_compressed, encode_image, jpeg_scale, jpeg_size_wh
from irdp_data.ingest import digest, pipeline
from irdp_data.ingest.digest import source_digest
from irdp_data.readers import open_recording, rosbags_reader
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter

T0_NS = 1_700_000_000_000_000_000
CAMERA = "/camera/color/image_raw/compressed"


def _textured(rng: np.random.Generator, wh: tuple[int, int]) -> np.ndarray:
    """Camera-like detail: smooth shapes plus sensor noise (what makes JPEG decoding cost)."""
    width, height = wh
    base = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 3)
    noisy = base.astype(np.int16) + rng.normal(0, 6, base.shape).astype(np.int16)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def _recording(path: Path, seconds: float, wh: tuple[int, int] = (320, 240), quality: int = 95) -> Path:
    """A bare MCAP: 30 Hz textured JPEG, 500 Hz wrench, 100 Hz pose (several chunks at 320x240)."""
    rng = np.random.default_rng(3)
    jpegs = [encode_image(_textured(rng, wh), "jpeg", quality) for _ in range(8)]
    events = []
    for kind, hz in (("camera", 30), ("wrench", 500), ("pose", 100)):
        for i, t in enumerate(T0_NS + np.arange(0, int(seconds * 1e9), round(1e9 / hz))):
            events.append((int(t) + {"camera": 15, "wrench": 1, "pose": 2}[kind] * 1_000_000, kind, i, int(t)))
    with RecordingWriter(path, "mcap", overwrite=True) as w:
        for log_t, kind, i, t in sorted(events):
            s = (t - T0_NS) * 1e-9
            if kind == "camera":
                w.write_compressed_image(CAMERA, t, log_t, jpegs[i % len(jpegs)])
            elif kind == "wrench":
                w.write_wrench("/ft_sensor/wrench", t, log_t, np.array([np.sin(s), 0.5, 3.0, 0.0, 0.1, -0.05]))
            else:
                w.write_pose("/tcp_pose", t, log_t, np.array([0.4, 0.01 * s, 0.2]), np.array([0.0, 0.0, 0.0, 1.0]))
    return path


@pytest.fixture(scope="module")
def textured_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _recording(tmp_path_factory.mktemp("speed") / "textured.mcap", 5.0)


# -- read-ahead ----------------------------------------------------------------------------------
def _batches(path: Path) -> list[list[tuple]]:
    with open_recording(path) as rec:
        return [list(b) for b in rec.raw_batches_by_conn(rec.readers([t.name for t in rec.topics]))]


def test_read_ahead_gives_rosbags_order_bounded_and_stops(textured_mcap: Path, monkeypatch) -> None:
    inflated: list[int] = []
    real = rosbags_reader._inflate
    monkeypatch.setattr(rosbags_reader, "_inflate", lambda f, c: inflated.append(1) or real(f, c))
    with open_recording(textured_mcap) as rec:
        readers = rec.readers([t.name for t in rec.topics])
        assert rec._plain_chunks() is not None and len(rec._plain_chunks()) >= 4  # several chunks
        n_chunks = len(rec._plain_chunks())
        it = rec.raw_batches_by_conn(readers)
        next(it)
        next(it)
        assert len(inflated) <= 2 + rosbags_reader._READ_AHEAD_CHUNKS  # never more than that ahead
        it.close()  # the caller stops early: the side thread goes, nothing more is read
        assert not [t for t in threading.enumerate() if t.name.startswith("irdp-read")]
        assert len(inflated) < n_chunks
        ahead = [m for b in rec.raw_batches_by_conn(readers) for m in b]
        rec._plain_chunks = lambda: None  # rosbags' own heap-merged reader
        plain = [m for b in rec.raw_batches_by_conn(readers) for m in b]
    assert [(k, t, bytes(d)) for k, t, d in ahead] == [(k, t, bytes(d)) for k, t, d in plain]


def test_a_damaged_chunk_is_reported_after_the_good_ones_before_it(textured_mcap: Path, tmp_path: Path) -> None:
    with open_recording(textured_mcap) as rec:
        chunks = rec._plain_chunks()
        target = chunks[2]
    data = bytearray(textured_mcap.read_bytes())
    at = target.chunk_start_offset + 9 + 40 + len(target.compression) + target.compressed_size // 2
    data[at : at + 64] = bytes(64)  # zeroed compressed bytes: zstd or the CRC refuses the chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    got = 0
    with open_recording(bad) as rec, pytest.raises(CorruptRecordingError, match="damaged recording"):
        for batch in rec.raw_batches_by_conn(rec.readers([t.name for t in rec.topics])):
            got += 1
            assert batch[-1][1] <= target.message_start_time
    assert got == 2  # the two chunks before it were delivered first
    assert not [t for t in threading.enumerate() if t.name.startswith("irdp-read")]


# -- start-up ------------------------------------------------------------------------------------
def test_ingest_imports_only_its_own_subcommand(tmp_path: Path) -> None:
    code = (
        "import sys; from irdp_data.cli import main; rc = main(['ingest', sys.argv[1], '--out', sys.argv[2]]); "
        "others = ['irdp_data.export.cli', 'irdp_data.inspect', 'irdp_data.info', 'irdp_data.replay', "
        "'irdp_data.ops_cli.merge', 'viewer.cli', 'rosbags.rosbag1']; "
        "print(rc, [m for m in others if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "missing.mcap"), str(tmp_path / "ds.zarr")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.split("\n")[0] == "2 []"  # the one-line error, and none of the other commands loaded
    listing = subprocess.run(
        [sys.executable, "-m", "pipelines.data_cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert all(name in listing for name in ("inspect", "ingest", "merge", "viz", "import-lerobot"))


def _last_line(code: str, recording: Path, out: Path, env: dict[str, str] | None = None) -> str:
    """The last line `python -c code RECORDING OUT` prints."""
    done = subprocess.run(
        [sys.executable, "-c", code, str(recording), str(out)], capture_output=True, text=True, check=True, env=env
    )
    return done.stdout.strip().splitlines()[-1]


def test_a_quiet_ingest_loads_no_tqdm_and_restores_the_collector(textured_mcap: Path, tmp_path: Path) -> None:
    code = (
        "import gc, sys; from irdp_data.cli import main; before = (gc.get_threshold(), gc.get_freeze_count()); "
        "rc = main(['ingest', sys.argv[1], '--out', sys.argv[2], '--no-progress']); "
        "print(rc, 'tqdm' in sys.modules, (gc.get_threshold(), gc.get_freeze_count()) == before)"
    )
    assert _last_line(code, textured_mcap, tmp_path / "ds.zarr") == "0 False True"
    assert open_dataset(tmp_path / "ds.zarr").n_steps > 0
    assert not list((tmp_path / "ds.zarr").rglob("*.partial"))


def test_the_first_input_hashes_before_the_pipeline_loads(textured_mcap: Path, tmp_path: Path) -> None:
    code = (
        "import sys; from irdp_data.ingest import digest; real, seen = digest._start, []; "
        "heavy = ('irdp_data.ingest.pipeline', 'irdp_data.readers', 'irdp_data.sync'); "
        "digest._start = lambda p: seen.append([m for m in heavy if m in sys.modules]) or real(p); "
        "from irdp_data.cli import main; rc = main(['ingest', sys.argv[1], '--out', sys.argv[2], '--no-progress']); "
        "print(rc, seen)"
    )
    assert _last_line(code, textured_mcap, tmp_path / "ds.zarr") == "0 [[]]"  # hashed once, none of them loaded yet
    ds = open_dataset(tmp_path / "ds.zarr")
    assert ds.n_episodes == 1 and ds.episode(0)["camera0_rgb"].shape[0] == ds.n_steps > 0


def test_the_command_line_runs_without_openblas_threads(textured_mcap: Path, tmp_path: Path) -> None:
    code = (
        "import os, sys; from irdp_data.cli import main; import cv2, numpy; "
        "blas_threads = len(os.listdir('/proc/self/task')) - 1; "
        "sys.argv = ['irdp-data', 'ingest', sys.argv[1], '--out', sys.argv[2], '--no-progress']; "
        "rc = main(); print(rc, blas_threads)"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    # no OpenBLAS worker threads (numpy's, OpenCV's) spinning beside the decoding
    assert _last_line(code, textured_mcap, tmp_path / "ds.zarr", env) == "0 0"
    assert open_dataset(tmp_path / "ds.zarr").n_steps > 0


def test_the_early_sha256_is_the_one_stored(textured_mcap: Path, tmp_path: Path, monkeypatch) -> None:
    started: list[Path] = []
    real = digest._start
    monkeypatch.setattr(digest, "_start", lambda p: started.append(p) or real(p))
    ds = tmp_path / "ds.zarr"
    assert main(["ingest", str(textured_mcap), "--out", str(ds), "--no-progress"]) == 0
    assert started == [textured_mcap]  # hashed once: before the store loaded, and that hash was used
    assert digest._prefetched == {}  # taken by the ingest, not left behind
    assert open_dataset(ds).attrs["episodes"][0]["sha256"] == source_digest(textured_mcap)[0]
    not_a_dataset = tmp_path / "file.zarr"
    not_a_dataset.write_text("x")
    assert main(["ingest", str(textured_mcap), "--out", str(not_a_dataset), "--no-progress"]) == 2
    assert digest._prefetched == {}  # nor by one that failed before reading: a later one hashes again


# -- scaled JPEG decoding --------------------------------------------------------------------------
@pytest.mark.parametrize("wh", [(640, 480), (321, 239), (17, 9)])
def test_jpeg_size_from_the_header(wh: tuple[int, int]) -> None:
    jpeg = encode_image(_textured(np.random.default_rng(0), wh), "jpeg", 90)
    assert jpeg_size_wh(jpeg) == wh
    assert jpeg_size_wh(encode_image(np.zeros((4, 5, 3), np.uint8), "png")) is None
    assert jpeg_size_wh(b"\xff\xd8 not really a jpeg") is None
    assert jpeg_size_wh(b"") is None


def test_jpeg_scale_is_the_largest_that_still_covers_the_target() -> None:
    assert jpeg_scale((640, 480), (320, 240)) == 2
    assert jpeg_scale((640, 480), (321, 240)) == 1
    assert jpeg_scale((1920, 1080), (320, 240)) == 4
    assert jpeg_scale((1920, 1080), (240, 135)) == 8
    assert jpeg_scale((641, 481), (81, 61)) == 8  # libjpeg rounds a scaled side up: 81 x 61
    assert jpeg_scale((640, 480), (640, 480)) == 1


def test_scaled_decode_stays_within_a_few_grey_levels() -> None:
    rng = np.random.default_rng(1)
    diffs = []
    for wh, target in (((640, 480), (320, 240)), ((640, 480), (160, 120)), ((640, 480), (96, 96))):
        jpeg = encode_image(_textured(rng, wh), "jpeg", 90)
        exact = decode_compressed("jpeg", jpeg, target)
        fast = decode_compressed("jpeg", jpeg, target, scaled=True)
        assert fast.shape == exact.shape == (target[1], target[0], 3) and fast.dtype == np.uint8
        assert np.array_equal(fast, decode_compressed("jpeg", jpeg, target, scaled=True))  # deterministic
        assert not np.array_equal(fast, exact)  # a different (DCT-domain) downscale: a setting of its own
        diffs.append(np.abs(fast.astype(int) - exact.astype(int)))
    assert max(d.mean() for d in diffs) < 1.5 and max(d.max() for d in diffs) <= 32
    # no smaller decode possible: the default's pixels exactly; and PNG is never scaled
    jpeg = encode_image(_textured(rng, (640, 480)), "jpeg", 90)
    assert np.array_equal(
        decode_compressed("jpeg", jpeg, (400, 300), scaled=True), decode_compressed("jpeg", jpeg, (400, 300))
    )
    png = encode_image(_textured(rng, (64, 48)), "png")
    assert np.array_equal(decode_compressed("png", png, (32, 24), scaled=True), decode_compressed("png", png, (32, 24)))


def test_scaled_decoding_is_the_default_stored_and_replayed(tmp_path: Path) -> None:
    rec = _recording(tmp_path / "big.mcap", 1.5, wh=(640, 480), quality=90)
    flags = ["--no-progress", "--image-size", "160x120"]
    exact, fast = tmp_path / "exact.zarr", tmp_path / "fast.zarr"
    assert main(["ingest", str(rec), "--out", str(fast), *flags]) == 0  # a new dataset: scaled
    assert main(["ingest", str(rec), "--out", str(exact), *flags, "--no-jpeg-scaled-decode"]) == 0
    a, b = open_dataset(exact), open_dataset(fast)
    assert a.attrs["ingest_config"]["jpeg_scaled_decode"] is False
    assert b.attrs["ingest_config"]["jpeg_scaled_decode"] is True
    assert b.episode_info(0)["ingest_config"]["jpeg_scaled_decode"] is True
    for key in a.keys:
        x, y = np.asarray(a.arrays[key][:]), np.asarray(b.arrays[key][:])
        if key == "camera0_rgb":
            assert x.shape == y.shape == (a.n_steps, 120, 160, 3)
            assert 0 < np.abs(x.astype(int) - y.astype(int)).mean() < 1.5
        else:
            assert np.array_equal(x, y), key
    frames = [decode_compressed("jpeg", m.msg.data, (160, 120)) for m in _camera_messages(rec)]
    first = np.asarray(a.arrays["camera0_rgb"][0])
    assert any(np.array_equal(first, f) for f in frames)  # --no-jpeg-scaled-decode: a full decode + resize
    # a dataset's episodes agree: the other decoding, asked for, is refused, the dataset left as it was
    other = _recording(tmp_path / "other.mcap", 1.0, (640, 480))
    with pytest.raises(DatasetError, match="jpeg_scaled_decode"):
        main_raises(["ingest", str(other), "--out", str(fast), *flags, "--no-jpeg-scaled-decode"])
    with pytest.raises(DatasetError, match="jpeg_scaled_decode"):
        main_raises(["ingest", str(other), "--out", str(exact), *flags, "--jpeg-scaled-decode"])
    assert open_dataset(fast).n_episodes == open_dataset(exact).n_episodes == 1
    # not told: an ingest into an existing dataset decodes as it did
    assert main(["ingest", str(other), "--out", str(exact), *flags]) == 0
    alone = tmp_path / "alone.zarr"
    assert main(["ingest", str(other), "--out", str(alone), *flags, "--no-jpeg-scaled-decode"]) == 0
    a = open_dataset(exact)
    assert a.n_episodes == 2 and a.episode_info(1)["ingest_config"]["jpeg_scaled_decode"] is False
    assert np.array_equal(a.episode(1)["camera0_rgb"], open_dataset(alone).episode(0)["camera0_rgb"])
    # live observations decode as the dataset says: replay equals the stored rows bit for bit
    for dataset, stored in ((fast, b.arrays["camera0_rgb"][:]), (exact, a.episode(0)["camera0_rgb"])):
        rows = tmp_path / "rows.npz"
        assert main(["replay", str(rec), "--dataset", str(dataset), "--rows-out", str(rows)]) == 0
        assert np.array_equal(np.load(rows)["camera0_rgb"], np.asarray(stored))


def test_parallel_workers_decode_as_the_target_dataset(tmp_path: Path) -> None:
    """--jobs stages are new datasets: they decode as the target says, not as a new one would."""
    recs = [_recording(tmp_path / f"r{i}.mcap", 0.6 + 0.1 * i, (640, 480)) for i in range(3)]
    flags = ["--no-progress", "--image-size", "160x120"]
    out, alone = tmp_path / "d.zarr", tmp_path / "alone.zarr"
    assert main(["ingest", str(recs[0]), "--out", str(out), *flags, "--no-jpeg-scaled-decode"]) == 0
    assert main(["ingest", str(recs[1]), str(recs[2]), "--out", str(out), *flags, "-j", "2"]) == 0
    assert main(["ingest", *map(str, recs), "--out", str(alone), *flags, "--no-jpeg-scaled-decode"]) == 0
    d, ref = open_dataset(out), open_dataset(alone)
    assert d.n_episodes == 3 and all(
        d.episode_info(i)["ingest_config"]["jpeg_scaled_decode"] is False for i in range(3)
    )

    def frames_by_source(ds) -> dict[str, np.ndarray]:  # workers commit in the order they finish
        return {ds.episode_info(i)["source"]: ds.episode(i, ["camera0_rgb"])["camera0_rgb"] for i in range(3)}

    got, want = frames_by_source(d), frames_by_source(ref)
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)


def _camera_messages(path: Path) -> list:
    with open_recording(path) as rec:
        return list(rec.messages([CAMERA]))


def test_a_dataset_from_before_the_option_counts_as_unscaled(tmp_path: Path) -> None:
    from irdp_data.ingest_config import IngestConfig, with_dataset_settings
    from irdp_data.store import DatasetWriter

    with DatasetWriter(tmp_path / "old.zarr") as w:
        new = pipeline.config_to_dict(with_dataset_settings(IngestConfig(), None))  # as a new dataset stores it
        stored = {k: v for k, v in new.items() if k != "jpeg_scaled_decode"}
        w.set_root_attrs(ingest_config=stored)
        assert with_dataset_settings(IngestConfig(), stored).jpeg_scaled_decode is False
        pipeline.check_dataset_config(w, IngestConfig())  # the default follows it
        pipeline.check_dataset_config(w, IngestConfig(jpeg_scaled_decode=False))
        with pytest.raises(DatasetError, match="jpeg_scaled_decode=False, got jpeg_scaled_decode=True"):
            pipeline.check_dataset_config(w, IngestConfig(jpeg_scaled_decode=True))
    assert with_dataset_settings(IngestConfig(), None).jpeg_scaled_decode is True  # a new dataset
    assert with_dataset_settings(IngestConfig(jpeg_scaled_decode=False), None).jpeg_scaled_decode is False


def main_raises(argv: list[str]) -> None:
    """The ingest's body without the CLI's one-line error handling, so the error can be checked."""
    import argparse

    from irdp_data.ingest.cli import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    run(p.parse_args(argv[1:]))
