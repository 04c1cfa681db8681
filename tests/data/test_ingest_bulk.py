"""The ingest's bulk path (Feeder.take_batch: numpy parsing per MCAP chunk, StampCleaner.push_many,
GridSync.add_wrenches / add_poses) gives exactly what the message-by-message path gives.

- push_many, wherever it accepts a batch, is repeated push: same output, same stats, same state;
- bulk_floats equals the struct parser message for message, and declines what it cannot take;
- whole ingests (bare MCAP, ROS 2 bag, ROS 1 bag; reordered stamps, an outlier stamp, repeats)
  with IRDP_BULK_PARSE on and off are identical array for array, sync report included; a NaN
  wrench, a stamp that goes back, a jump give the same error (class, message, time) both ways.
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest
from recording_factory import write_recording
from rosbags.typesys import Stores, get_typestore

from irdp_data.errors import IrdpError
from irdp_data.ingest import feed as feed_module
from irdp_data.ingest import ingest_file
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers import _common
from irdp_data.readers._fastcdr import bulk_floats, fast_parser
from irdp_data.store import DatasetWriter, open_dataset
from irdp_data.sync import StampCleaner, StampRefusal

STORE = get_typestore(Stores.ROS2_HUMBLE)
WRENCH, POSE = "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/PoseStamped"


# -- StampCleaner.push_many ---------------------------------------------------------------------
def _one_by_one(c: StampCleaner, ts: list[int]) -> list:
    out = []
    for t in ts:
        out += c.push(t, ("item", t))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_push_many_is_repeated_push(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # mostly regular 1 ms steps, with repeats, swaps (late by a sample), lone outliers and a jump
    ts = (1_000_000_000 + np.cumsum(rng.choice([1_000_000, 0, 2_500_000], 3000, p=[0.985, 0.005, 0.01]))).tolist()
    for i in rng.integers(1, len(ts) - 1, 20):
        ts[i], ts[i + 1] = ts[i + 1], ts[i]
    for i in rng.integers(1, len(ts), 3):
        ts[i] += 5_000_000_000  # lone stamp far ahead
    a, b = StampCleaner(10_000_000, 1_000_000_000), StampCleaner(10_000_000, 1_000_000_000)
    expected = _one_by_one(a, ts)
    got, taken, pos = [], 0, 0
    while pos < len(ts):
        part = ts[pos : pos + int(rng.integers(1, 60))]
        pos += len(part)
        res = b.push_many(part, [("item", t) for t in part])
        if res is None:
            got += _one_by_one(b, part)
        else:
            taken += len(part)
            got += list(zip(*res))
    got += b.finish()
    expected += a.finish()
    assert got == expected
    assert dataclasses.asdict(a.stats) == dataclasses.asdict(b.stats)
    assert taken > len(ts) // 3  # the bulk path did take most regular batches


def test_push_many_declines_without_changing_anything() -> None:
    c = StampCleaner(10, 1000)
    assert c.push_many([5, 6, 7], ["a", "b", "c"]) == ([], [])  # held: inside the reorder window
    before = (list(c._held_t), dataclasses.asdict(c.stats))
    for bad in ([9, 8], [7, 8], [10, 2000], [8, 8]):  # out of order, repeat of a held one, jump, repeat
        assert c.push_many(bad, ["x"] * len(bad)) is None
        assert (list(c._held_t), dataclasses.asdict(c.stats)) == before
    c.push(5000, "suspect")  # a suspect stamp pending: only push can judge it
    assert c.push_many([5001], ["y"]) is None
    with pytest.raises(StampRefusal):
        c.finish()


# -- bulk_floats ----------------------------------------------------------------------------------
def _wrench_bytes(frame_id: str, values: list[float], sec: int = 1_700_000_000, nsec: int = 5) -> bytes:
    T = STORE.types
    head = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)
    v = [T["geometry_msgs/msg/Vector3"](x=a, y=b, z=c) for a, b, c in (values[:3], values[3:])]
    msg = T[WRENCH](header=head, wrench=T["geometry_msgs/msg/Wrench"](force=v[0], torque=v[1]))
    return bytes(STORE.serialize_cdr(msg, WRENCH))


def _pose_bytes(frame_id: str, values: list[float], sec: int) -> bytes:
    T = STORE.types
    head = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=999_999_999), frame_id=frame_id
    )
    p = T["geometry_msgs/msg/Point"](x=values[0], y=values[1], z=values[2])
    q = T["geometry_msgs/msg/Quaternion"](x=values[3], y=values[4], z=values[5], w=values[6])
    msg = T[POSE](header=head, pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q))
    return bytes(STORE.serialize_cdr(msg, POSE))


@pytest.mark.parametrize("frame_id", ["", "a", "tcp", "base", "sensor_link", "ft_sensor_link_x", "\u00e9t\u00e9"])
def test_bulk_floats_equals_the_struct_parser(frame_id: str) -> None:
    rng = np.random.default_rng(len(frame_id))
    for msgtype, width, make in ((WRENCH, 6, _wrench_bytes), (POSE, 7, _pose_bytes)):
        datas = [make(frame_id, rng.normal(size=width).tolist(), sec=int(s)) for s in rng.integers(-5, 2**31 - 1, 40)]
        one = fast_parser(STORE.fielddefs, msgtype)
        expected = [one(d) for d in datas]
        got = bulk_floats(datas, width)
        if frame_id == "":  # an empty string is written as a bare NUL: the struct parser takes it too
            assert all(e is not None for e in expected)
        assert got is not None
        t_ns, values = got
        assert t_ns.tolist() == [e[0] for e in expected]
        flat = [list(e[1]) if width == 6 else [*e[1], *e[2]] for e in expected]
        assert values.tolist() == flat


def test_bulk_floats_declines_what_it_cannot_take() -> None:
    good = [_wrench_bytes("tcp", [1.0] * 6) for _ in range(3)]
    assert bulk_floats(good, 6) is not None
    assert bulk_floats([], 6) is None
    assert bulk_floats([*good, _wrench_bytes("tcpx", [1.0] * 6)], 6) is None  # another length
    assert bulk_floats([*good, _wrench_bytes("tca", [1.0] * 6)], 6) is None  # another frame_id
    assert bulk_floats([*good, b"\x01\x01" + good[0][2:]], 6) is None  # big-endian
    bad_utf8 = [d[:16] + b"\xff\xfe" + d[18:] for d in good]
    assert bulk_floats(bad_utf8, 6) is None
    assert bulk_floats([d + b"\x00" * 8 for d in good], 6) is None  # longer than the layout
    assert bulk_floats([d[:-8] for d in good], 6) is None  # shorter
    assert bulk_floats([struct.pack("<4sII", b"\x00\x01\x00\x00", 1, 1)], 6) is None


# -- whole ingests, bulk on and off ---------------------------------------------------------------
def _ingest(rec: Path, out: Path, bulk: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[dict, dict] | str:
    monkeypatch.setenv(feed_module.BULK_ENV, "1" if bulk else "0")
    cfg = IngestConfig(image_size=(32, 24))
    try:
        with DatasetWriter(out) as w:
            ingest_file(rec, w, cfg, progress=False, log=lambda text: None)
    except IrdpError as err:
        return f"{type(err).__name__}: {err}"
    ds = open_dataset(out)
    prov = ds.attrs["episodes"][0]
    return ds.episode(0), {k: prov[k] for k in ("sync_report", "warnings", "rates_hz")}


def _count_bulk(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    taken = [0]
    real = feed_module.Feeder._take_many

    def spy(self, kind, datas):  # noqa: ANN001, ANN202
        ok = real(self, kind, datas)
        taken[0] += len(datas) if ok else 0
        return ok

    monkeypatch.setattr(feed_module.Feeder, "_take_many", spy)
    return taken


CASES = [
    dict(),
    dict(wrench_fault="shuffle"),
    dict(wrench_fault="outlier"),
    dict(wrench_fault="repeat", stamp_jitter_s=0.0003),
    dict(nan_wrench_at_s=1.4),
    dict(wrench_fault="backwards"),
    dict(wrench_fault="jump"),
]


# ROS 1 bags take no bulk batch (no struct parsers): both switch settings run the same code, so
# one clean and one refused case show it. A ROS 2 bag's batches go through the same Feeder code as
# an MCAP's: the default run takes its clean and refused case, `-m slow` every fault.
FORMAT_CASES = (
    [("mcap", case) for case in range(len(CASES))]
    + [
        ("ros2", case) if case in (0, 4) else pytest.param("ros2", case, marks=pytest.mark.slow)
        for case in range(len(CASES))
    ]
    + [("ros1", 0), ("ros1", 4)]
)


@pytest.mark.parametrize(("fmt", "case"), FORMAT_CASES)
def test_ingest_bulk_equals_message_by_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str, case: int
) -> None:
    rec = tmp_path / ("rec.bag" if fmt == "ros1" else "rec.mcap" if fmt == "mcap" else "rec")
    # raw 320x240 frames fill a 1 MiB MCAP chunk every ~5 frames: ~20 chunks, each a bulk batch;
    # bags are read in batches of _BATCH records, made small here so there are many too (their
    # frames' size changes nothing there: small ones)
    image_wh = (320, 240) if fmt == "mcap" else (32, 24)
    write_recording(rec, fmt, duration_s=3.0, camera="rgb8", image_wh=image_wh, **CASES[case])
    monkeypatch.setattr(_common, "_BATCH", 97)
    taken = _count_bulk(monkeypatch)
    bulk = _ingest(rec, tmp_path / "bulk.zarr", True, monkeypatch)
    n_bulk = taken[0]
    one = _ingest(rec, tmp_path / "one.zarr", False, monkeypatch)
    assert taken[0] == n_bulk  # switched off, the bulk path takes nothing
    if CASES[case].get("nan_wrench_at_s") or CASES[case].get("wrench_fault") in ("backwards", "jump"):
        assert isinstance(bulk, str) and bulk == one, (bulk, one)
        assert "/ft_sensor" in bulk or "wrench" in bulk
    else:
        assert not isinstance(bulk, str) and not isinstance(one, str), (bulk, one)
        arrays_b, prov_b = bulk
        arrays_o, prov_o = one
        assert prov_b == prov_o
        assert arrays_b.keys() == arrays_o.keys()
        for key in arrays_o:
            np.testing.assert_array_equal(arrays_b[key], arrays_o[key], err_msg=key)
            assert arrays_b[key].dtype == arrays_o[key].dtype
    if fmt == "ros1":
        assert n_bulk == 0  # ROS 1 bags have no struct parsers: message by message
    elif CASES[case] in (dict(), dict(wrench_fault="outlier")):
        assert n_bulk > 1000  # most of the ~1800 wrench and pose messages went the bulk way
    else:  # the pose at least; a batch of wrench with a stamp out of order or repeated goes one by one
        assert n_bulk > 250
