"""`irdp-data import-lerobot` on a dataset from the internet: its paths stay inside its folder,
its templates fill only LeRobot's placeholders, its values are bounded as an ingest bounds them,
and every refusal is one line that leaves no dataset behind. Labels survive export -> import."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from irdp_data.cli import main
from irdp_data.export.lerobot import LerobotExportConfig, export_lerobot
from irdp_data.ingest.feed import MAX_FORCE_N
from irdp_data.store import open_dataset


@pytest.fixture(scope="module")
def exported(sim_dataset, tmp_path_factory) -> Path:
    return export_lerobot(sim_dataset, tmp_path_factory.mktemp("hostile") / "lr", LerobotExportConfig(), progress=False)


@pytest.fixture
def copy(exported, tmp_path) -> Path:
    """A private copy of the export for a test to damage."""
    return Path(shutil.copytree(exported, tmp_path / "lr"))


def _import(src: Path, out: Path, *flags: str) -> int:
    return main(["import-lerobot", str(src), "--out", str(out), "--no-progress", *flags])


def _refused(src: Path, out: Path, capsys, *words: str, flags: tuple[str, ...] = ()) -> str:
    """The import fails with one line holding `words` and leaves no dataset."""
    capsys.readouterr()
    assert _import(src, out, *flags) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err, err
    for word in words:
        assert word in err, err
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}*")), list(out.parent.glob(f".{out.name}*"))
    return err


def _set_info(root: Path, **changes) -> None:
    path = root / "meta" / "info.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def _outside_copy_of_data(root: Path, tmp_path: Path) -> Path:
    """The data files also outside the dataset, so a path that escapes would find them."""
    outside = tmp_path / "outside"
    shutil.copytree(root / "data", outside)
    return outside


@pytest.mark.parametrize(
    "template",
    [
        "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "{absolute}/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
    ],
)
def test_data_path_may_not_leave_the_folder(copy, tmp_path, capsys, template) -> None:
    outside = _outside_copy_of_data(copy, tmp_path)
    _set_info(copy, data_path=template.replace("{absolute}", str(outside)))
    _refused(copy, tmp_path / "x.zarr", capsys, "data_path", "leaves the dataset folder")


def test_a_symlink_out_of_the_folder_is_refused(copy, tmp_path, capsys) -> None:
    outside = _outside_copy_of_data(copy, tmp_path)
    shutil.rmtree(copy / "data")
    (copy / "data").symlink_to(outside, target_is_directory=True)
    _refused(copy, tmp_path / "x.zarr", capsys, "data_path", "outside the dataset folder")


def test_video_path_may_not_leave_the_folder(copy, tmp_path, capsys) -> None:
    shutil.copytree(copy / "videos", tmp_path / "vids")
    _set_info(copy, video_path="../vids/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    _refused(copy, tmp_path / "x.zarr", capsys, "video_path", "leaves the dataset folder")


@pytest.mark.parametrize(
    "placeholder",
    ["{chunk_index.__class__.__mro__}", "{chunk_index[0]}", "{episode_index:03d}", "{chunk_index!r}", "{}"],
)
def test_only_lerobots_placeholders_are_filled(copy, tmp_path, capsys, placeholder) -> None:
    _set_info(copy, data_path=f"data/chunk-{placeholder}/file-{{file_index:03d}}.parquet")
    _refused(copy, tmp_path / "x.zarr", capsys, "unknown placeholder", "{chunk_index}")


def _rewrite_data(root: Path, column: str, edit) -> None:
    """Replace `column` of every data file by `edit(rows as a list of lists)`."""
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        t = pq.read_table(path)
        rows = edit(t.column(column).to_pylist())
        t = t.set_column(t.column_names.index(column), column, pa.array(rows, pa.list_(pa.float32())))
        pq.write_table(t, path)


def test_a_state_row_of_the_wrong_length_is_one_line(copy, tmp_path, capsys) -> None:
    _rewrite_data(copy, "observation.state", lambda rows: [r[:5] if i == 7 else r for i, r in enumerate(rows)])
    _refused(copy, tmp_path / "x.zarr", capsys, "observation.state", "row 7 has 5 values")


@pytest.mark.parametrize(("column", "value"), [(0, 1e38), (2, 2 * MAX_FORCE_N), (4, 1e30)])
def test_an_absurd_wrench_is_refused_as_the_ingest_refuses_it(copy, tmp_path, capsys, column, value) -> None:
    def poison(rows):
        rows[3][column] = value
        return rows

    _rewrite_data(copy, "observation.wrench", poison)
    _refused(copy, tmp_path / "x.zarr", capsys, "observation.wrench", "absurd", "frame 3")


def _rewrite_episodes(root: Path, column: str, values: list) -> None:
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(path)
    t = t.set_column(t.column_names.index(column), column, pa.array(values, t.schema.field(column).type))
    pq.write_table(t, path)


def test_a_nan_from_timestamp_is_refused_not_a_partial_import(copy, tmp_path, capsys) -> None:
    column = "videos/observation.images.camera0/from_timestamp"
    _rewrite_episodes(
        copy,
        column,
        [float("nan"), *pq.read_table(copy / "meta/episodes/chunk-000/file-000.parquet")[column].to_pylist()[1:]],
    )
    _refused(copy, tmp_path / "x.zarr", capsys, "from_timestamp", "nan")


def test_a_chunk_index_that_is_not_an_integer_is_refused(copy, tmp_path, capsys) -> None:
    path = copy / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(path)
    t = t.set_column(t.column_names.index("data/chunk_index"), "data/chunk_index", pa.array(["../..", "0"]))
    pq.write_table(t, path)
    _refused(copy, tmp_path / "x.zarr", capsys, "data/chunk_index", "expected an integer")


def test_success_labels_survive_export_and_import(sim_dataset, exported, tmp_path, capsys) -> None:
    src = open_dataset(sim_dataset)
    labels = [(p.get("task"), p.get("success"), p.get("tags")) for p in src.attrs["episodes"]]
    assert any(success is not None for _, success, _ in labels)  # the sim labels its episodes
    back_path = tmp_path / "back.zarr"
    assert _import(exported, back_path, "--no-camera") == 0
    back = open_dataset(back_path)
    assert [(p.get("task"), p.get("success"), p.get("tags")) for p in back.attrs["episodes"]] == labels
    # so the selection finds the same episodes in both
    n_ok = sum(success is True for _, success, _ in labels)
    for ds, name in ((sim_dataset, "a"), (back_path, "b")):
        out = tmp_path / f"ok_{name}.zarr"
        code = main(["filter", str(ds), "--out", str(out), "--success-only"])
        assert (code, open_dataset(out).n_episodes if code == 0 else 0) == ((0, n_ok) if n_ok else (2, 0))
