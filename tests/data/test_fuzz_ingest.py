"""Seeded fuzzing of the ingest over the three formats, and of its image decoding.

Each case damages a real recording written by the libraries' writers (truncation, bit flips, a
zeroed 4 KiB block, a duplicated chunk or byte range, a cut header) and ingests it into a copy
of a one-episode dataset. Every case must end one of two ways:
  - a clean refusal: exit 2, exactly one `error:` line naming the file, no traceback, and the
    dataset byte-identical to before (no temporary folders left beside it);
  - a complete, correct episode: exit 0 and every array equal to the clean file's episode.
One exception, a limit of the formats rather than of the ingest: ROS 1 bags, sqlite3 bags and
rosbags-written MCAP chunks carry no checksum over message payloads, so a flipped bit inside a
float of one message is valid data to any reader. There, a bit-flip case may also be ingested
with the same grid stamps and at most two changed rows per flipped bit (the rows interpolating
across that message). The bare MCAP (chunk CRCs) gets no such allowance. The default run covers
48 cases (every format with every mutation, two seeds each); `-m slow` runs the next 48 seeds and
a bigger sweep with other seeds (600 cases: 3 such flips).

Camera frames are fuzzed on their own: damaged, cut, padded JPEG and PNG bytes and headers
declaring other sizes are either decoded to the asked size or refused with a DecodeError,
never anything else, and never decoded past the pixel cap.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot
from recording_factory import write_recording

from irdp_data.cli_runner import run_cli
from irdp_data.store import open_dataset

FORMATS = [  # (fmt, ros2 storage, name)
    ("mcap", "mcap", "rec.mcap"),
    ("ros2", "mcap", "rec_ros2_mcap"),
    ("ros2", "sqlite3", "rec_ros2_sqlite3"),
    ("ros1", "mcap", "rec.bag"),
]
MUTATIONS = ("truncate", "bitflip", "zero_block", "duplicate_chunk", "duplicate_range", "cut_header")


def _cli(*argv: object) -> int:
    return run_cli("irdp-data", "test", {"ingest": "irdp_data.ingest.cli"}, [*map(str, argv)])


def _data_file(rec: Path) -> Path:
    """The file holding the messages: the recording itself, or the bag directory's storage file."""
    if rec.is_dir():
        (inner,) = [p for p in rec.iterdir() if p.suffix in (".mcap", ".db3")]
        return inner
    return rec


def _mcap_chunk_spans(data: bytes) -> list[tuple[int, int]]:
    """(offset, length) of every chunk record (opcode 0x06) of an MCAP file, walking its records."""
    spans, pos = [], 8
    while pos + 9 <= len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x06:
            spans.append((pos, 9 + length))
        if op == 0x0F or length > len(data):  # footer, or garbage
            break
        pos += 9 + length
    return spans


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    n = len(data)
    if kind == "truncate":
        return data[: int(rng.integers(1, n))]
    if kind == "bitflip":
        buf = bytearray(data)
        for pos in rng.integers(0, n, int(rng.integers(1, 9))):
            buf[pos] ^= 1 << int(rng.integers(0, 8))
        return bytes(buf)
    if kind == "zero_block":
        start = int(rng.integers(0, max(1, n // 4096))) * 4096
        return data[:start] + bytes(min(4096, n - start)) + data[start + 4096 :]
    if kind == "duplicate_chunk":
        spans = _mcap_chunk_spans(data) if data[:8] == b"\x89MCAP0\r\n" else []
        if spans:
            off, length = spans[int(rng.integers(0, len(spans)))]
            return data[: off + length] + data[off : off + length] + data[off + length :]
        kind = "duplicate_range"  # other formats: a repeated byte range
    if kind == "duplicate_range":
        a = int(rng.integers(0, n - 1))
        b = min(n, a + int(rng.integers(16, 8192)))
        return data[:b] + data[a:b] + data[b:]
    if kind == "cut_header":
        return data[int(rng.integers(1, 64)) :] if rng.random() < 0.5 else data[: int(rng.integers(1, 64))]
    raise ValueError(kind)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path, dict[str, np.ndarray], dict]]:
    """name -> (clean recording, one-episode dataset of another recording, the clean file's episode,
    what a reader sees of that dataset: its copies start equal to it)."""
    root = tmp_path_factory.mktemp("fuzz")
    out = {}
    for fmt, storage, name in FORMATS:
        rec = root / name
        write_recording(
            rec, fmt, storage, duration_s=1.2, camera_hz=10.0, wrench_hz=200.0, pose_hz=50.0, image_wh=(16, 12)
        )
        other = root / f"other-{name}"
        write_recording(
            other, fmt, storage, duration_s=0.8, camera_hz=10.0, wrench_hz=200.0, pose_hz=50.0, image_wh=(16, 12)
        )
        base, ref = root / f"base-{name}.zarr", root / f"ref-{name}.zarr"
        assert _cli("ingest", other, "--out", base, "--no-progress") == 0
        assert _cli("ingest", rec, "--out", ref, "--no-progress") == 0
        out[name] = (rec, base, open_dataset(ref).episode(0), snapshot(base))
    return out


def _run_case(
    tmp: Path, rec: Path, base: Path, ref: dict[str, np.ndarray], before: dict, kind: str, seed: int, capsys
) -> str:
    """Damage a copy of `rec`, ingest it into a copy of `base`; returns "refused" or "ingested"."""
    rng = np.random.default_rng(seed)
    case = tmp / f"case-{seed}"
    case.mkdir()
    bad = case / rec.name
    if rec.is_dir():
        shutil.copytree(rec, bad)
    else:
        shutil.copy(rec, bad)
    target = _data_file(bad)
    target.write_bytes(mutate(target.read_bytes(), kind, rng))
    out = case / "d.zarr"
    shutil.copytree(base, out)
    capsys.readouterr()
    code = _cli("ingest", bad, "--out", out, "--no-progress")
    err = capsys.readouterr().err
    where = f"{kind} seed {seed} on {rec.name}: exit {code}\n{err}"
    assert "Traceback" not in err, where
    leftovers = sorted(p.name for p in case.iterdir() if p.name.startswith(".d.zarr") and p.name != ".d.zarr.lock")
    assert not leftovers, (where, leftovers)
    if code == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and str(bad) in lines[0], where
        assert snapshot(out) == before, where
        shutil.rmtree(case)
        return "refused"
    assert code == 0, where
    ds = open_dataset(out)
    assert ds.n_episodes == 2, where
    got = ds.episode(1)
    changed: set[int] = set()
    for key, value in ref.items():
        assert got[key].shape == value.shape, (where, key)
        changed |= set(np.nonzero((got[key] != value).reshape(len(value), -1).any(axis=1))[0].tolist())
    if changed and kind == "bitflip" and rec.name != "rec.mcap":  # no payload checksum (see the docstring)
        flipped = int(np.unpackbits(np.frombuffer(_xor(rec, bad), np.uint8)).sum())
        assert np.array_equal(got["timestamp"], ref["timestamp"]) and len(changed) <= 2 * flipped, (where, changed)
        shutil.rmtree(case)
        return "ingested with flipped values"
    assert not changed, (where, sorted(changed))
    shutil.rmtree(case)
    return "ingested"


def _xor(rec: Path, bad: Path) -> bytes:
    a, b = _data_file(rec).read_bytes(), _data_file(bad).read_bytes()
    return bytes(x ^ y for x, y in zip(a, b))


def _sweep(clean, tmp_path, capsys, seeds: range) -> dict[str, int]:
    tally: dict[str, int] = {}
    for seed in seeds:
        name = FORMATS[seed % len(FORMATS)][2]
        kind = MUTATIONS[(seed // len(FORMATS)) % len(MUTATIONS)]
        rec, base, ref, before = clean[name]
        result = _run_case(tmp_path, rec, base, ref, before, kind, seed, capsys)
        tally[result] = tally.get(result, 0) + 1
    return tally


DEFAULT_SEEDS = range(48)  # 4 formats x 6 mutations x 2 seeds


def test_fuzzed_recordings_are_refused_cleanly_or_ingested_correctly(clean, tmp_path, capsys):
    tally = _sweep(clean, tmp_path, capsys, DEFAULT_SEEDS)
    assert tally.get("refused", 0) > len(DEFAULT_SEEDS) // 2  # most damage must be noticed, not only survived


@pytest.mark.slow
def test_fuzz_bigger_sweep(clean, tmp_path, capsys):
    more = range(DEFAULT_SEEDS.stop, 2 * DEFAULT_SEEDS.stop)  # two more seeds of every format and mutation
    tally = _sweep(clean, tmp_path, capsys, more)
    assert tally.get("refused", 0) > len(more) // 2
    _sweep(clean, tmp_path, capsys, range(1000, 1600))


def _mutated_image(data: bytes, rng: np.random.Generator) -> bytes:
    """One random damage of an encoded frame: overwritten bytes, a cut, inserted bytes, a
    truncation, or a header that declares another size."""
    out = bytearray(data)
    kind = rng.integers(5)
    at = int(rng.integers(2, len(out) - 2))
    span = int(rng.integers(1, 32))
    if kind == 0:
        out[at : at + span] = rng.integers(0, 256, len(out[at : at + span]), dtype=np.uint8).tobytes()
    elif kind == 1:
        del out[at : at + span]
    elif kind == 2:
        out[at:at] = rng.integers(0, 256, span, dtype=np.uint8).tobytes()
    elif kind == 3:
        del out[at:]
    else:  # the declared size: JPEG SOF0 height/width, PNG IHDR width/height
        size = int(rng.choice([0, 1, 7, 65500, 1 << 20]))
        if out[:2] == b"\xff\xd8":
            sof = out.find(b"\xff\xc0")
            out[sof + 5 : sof + 9] = np.array([size, size], ">u2").tobytes() if size < 65536 else b"\xff" * 4
        else:
            out[16:24] = np.array([size, size], ">u4").tobytes()
    return bytes(out)


def test_fuzzed_frames_decode_to_the_asked_size_or_are_refused():
    from irdp_data.errors import DecodeError
    from irdp_data.images import MAX_IMAGE_PIXELS, decode_compressed, encode_image, encoded_size_wh

    rng = np.random.default_rng(2026)
    frame = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    outcomes = {"decoded": 0, "refused": 0}
    for fmt in ("jpeg", "png"):
        data = encode_image(frame, fmt, 90)
        for _ in range(150):
            bad = _mutated_image(data, rng)
            declared = encoded_size_wh(bad)
            try:
                rgb = decode_compressed(fmt, bad, (16, 12), file="f.mcap", topic="/cam", t_ns=0)
            except DecodeError as err:
                assert "\n" not in str(err) and str(err).startswith("f.mcap, topic /cam")
                outcomes["refused"] += 1
                continue
            assert rgb.shape == (12, 16, 3) and rgb.dtype == np.uint8
            assert declared is not None and declared[0] * declared[1] <= MAX_IMAGE_PIXELS
            outcomes["decoded"] += 1
    assert outcomes["refused"] > 0 and outcomes["decoded"] > 0, outcomes
