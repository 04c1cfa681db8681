"""`irdp-data viz DATASET --save`: the saved .rrd read back holds the episode's values, row for row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from viewer_data import camera_like_frames, helix_episode, viz, write_dataset

from irdp_data.compliance import StiffnessParams, stiffness_matrix
from viewer import entities as ent
from viewer.dataset_view import compliance_ellipsoids, seconds_to_ns, stiffness_params_from_attrs
from viewer.rrd import read_rrd


@pytest.fixture(scope="module")
def saved(helix_dataset: tuple[Path, list], tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    path, episodes = helix_dataset
    out = tmp_path_factory.mktemp("rrd") / "ep1.rrd"
    assert viz(str(path), "--episode", "1", "--jpeg-quality", "0", "--save", str(out)) == 0  # raw frames: exact
    return read_rrd(out), episodes[1]


def _column(data: dict, entity: str, component: str) -> np.ndarray:
    return data[entity].temporal[component].stacked()


def test_every_entity_has_one_row_per_step_on_both_timelines(saved: tuple[dict, dict]) -> None:
    data, ep = saved
    n = len(ep["timestamp"])
    expected = {
        f"{ent.CAMERA}/rgb": "Image:buffer",
        ent.TCP: "Transform3D:translation",
        ent.FORCE_ARROW: "Arrows3D:vectors",
        ent.VIRTUAL_TARGET: "Points3D:positions",
        ent.TCP_TO_TARGET: "LineStrips3D:strips",
        ent.STIFFNESS_ELLIPSOID: "Ellipsoids3D:half_sizes",
        ent.FORCE_TCP: "Scalars:scalars",
        ent.TORQUE_TCP: "Scalars:scalars",
        ent.FORCE_WORLD: "Scalars:scalars",
        ent.TORQUE_WORLD: "Scalars:scalars",
        ent.FORCE_NORM_SERIES: "Scalars:scalars",
        ent.STIFFNESS: "Scalars:scalars",
        ent.TCP_TO_TARGET_DISTANCE: "Scalars:scalars",
    }
    t_ns = seconds_to_ns(ep["timestamp"])
    for entity, component in expected.items():
        column = data[entity].temporal[component]
        assert column.n_rows == n, entity
        np.testing.assert_array_equal(column.times[ent.TIME], t_ns, err_msg=entity)
        np.testing.assert_array_equal(column.times[ent.STEP], np.arange(n), err_msg=entity)


def test_values_equal_the_dataset(saved: tuple[dict, dict]) -> None:
    data, ep = saved
    n = len(ep["timestamp"])
    np.testing.assert_array_equal(_column(data, f"{ent.CAMERA}/rgb", "Image:buffer"), ep["camera0_rgb"].reshape(n, -1))
    np.testing.assert_array_equal(_column(data, ent.TCP, "Transform3D:translation")[:, 0], ep["tcp_pos"])
    np.testing.assert_array_equal(_column(data, ent.TCP, "Transform3D:quaternion")[:, 0], ep["tcp_quat"])
    np.testing.assert_allclose(_column(data, ent.FORCE_TCP, "Scalars:scalars"), ep["wrench_tcp"][:, :3])
    np.testing.assert_allclose(_column(data, ent.TORQUE_TCP, "Scalars:scalars"), ep["wrench_tcp"][:, 3:])
    np.testing.assert_allclose(_column(data, ent.FORCE_WORLD, "Scalars:scalars"), ep["wrench_world"][:, :3])
    np.testing.assert_allclose(_column(data, ent.TORQUE_WORLD, "Scalars:scalars"), ep["wrench_world"][:, 3:])
    np.testing.assert_allclose(_column(data, ent.STIFFNESS, "Scalars:scalars")[:, 0], ep["stiffness"])
    np.testing.assert_allclose(_column(data, ent.VIRTUAL_TARGET, "Points3D:positions")[:, 0], ep["virtual_target"])
    strips = _column(data, ent.TCP_TO_TARGET, "LineStrips3D:strips")
    np.testing.assert_allclose(strips[:, 0], ep["tcp_pos"])
    np.testing.assert_allclose(strips[:, 1], ep["virtual_target"])
    norm = np.linalg.norm(ep["wrench_world"][:, :3].astype(np.float64), axis=1)
    np.testing.assert_allclose(_column(data, ent.FORCE_NORM_SERIES, "Scalars:scalars")[:, 0], norm, rtol=1e-6)
    distance_mm = 1000 * np.linalg.norm(ep["virtual_target"].astype(np.float64) - ep["tcp_pos"], axis=1)
    np.testing.assert_allclose(
        _column(data, ent.TCP_TO_TARGET_DISTANCE, "Scalars:scalars")[:, 0], distance_mm, rtol=1e-6
    )
    arrows = _column(data, ent.FORCE_ARROW, "Arrows3D:vectors")[:, 0]
    np.testing.assert_allclose(arrows, 0.01 * ep["wrench_world"][:, :3], rtol=1e-6, atol=1e-9)


def test_thresholds_span_the_episode_and_series_are_named(saved: tuple[dict, dict]) -> None:
    data, ep = saved
    t_ns = seconds_to_ns(ep["timestamp"])
    params = StiffnessParams()
    for entity, value in ((ent.F_MIN, params.f_min_n), (ent.F_MAX, params.f_max_n)):
        column = data[entity].temporal["Scalars:scalars"]
        np.testing.assert_array_equal(column.times[ent.TIME], [t_ns[0], t_ns[-1]])
        np.testing.assert_array_equal(column.stacked()[:, 0], [value, value])
    assert data[ent.FORCE_TCP].static["SeriesLines:names"] == ["Fx [N]", "Fy [N]", "Fz [N]"]
    assert data[ent.TORQUE_WORLD].static["SeriesLines:names"] == ["Tx [N m]", "Ty [N m]", "Tz [N m]"]
    assert data[ent.STIFFNESS].static["SeriesLines:names"] == ["k_adp [N/m]"]


def test_the_file_carries_the_blueprint(helix_dataset: tuple[Path, list], tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    out = tmp_path / "ep0.rrd"
    assert viz(str(helix_dataset[0]), "--save", str(out)) == 0
    reader = RrdReader(out)
    assert [r.application_id for r in reader.recordings()] == ["irdp"]
    assert len(reader.blueprints()) == 1


def test_compliance_ellipsoid_matches_the_stiffness_matrix() -> None:
    params = StiffnessParams()
    force = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [4.0, -2.0, 7.0], [0.0, 0.0, -9.0]])
    half_sizes, quats = compliance_ellipsoids(force, params, scale_m=0.03)
    from scipy.spatial.transform import Rotation

    axes = Rotation.from_quat(quats).as_matrix()
    for i, k_matrix in enumerate(stiffness_matrix(force, params)):
        stiffness_along_axes = 0.03 * params.k_min_n_per_m / half_sizes[i]
        np.testing.assert_allclose(axes[i] @ np.diag(stiffness_along_axes) @ axes[i].T, k_matrix, rtol=1e-9, atol=1e-6)
    assert np.allclose(half_sizes[0], 0.03 * 200 / 10000)  # no force: a small sphere (stiff everywhere)
    assert half_sizes[3].max() == pytest.approx(0.03)  # |f| >= f_max: k_min along the force


def test_stiffness_parameters_are_read_from_the_attributes() -> None:
    assert stiffness_params_from_attrs({}) == StiffnessParams()
    custom = stiffness_params_from_attrs({"stiffness": {"f_min_n": 1.0, "f_max_n": 6.0, "future_key": "x"}})
    assert (custom.f_min_n, custom.f_max_n, custom.k_max_n_per_m) == (1.0, 6.0, 10000.0)
    nested = stiffness_params_from_attrs({"ingest_config": {"stiffness": {"k_min_n_per_m": 300.0}}})
    assert nested.k_min_n_per_m == 300.0
    # what the ingest writes: `stiffness_params` at the root, beside the resolved ingest config
    both = {"stiffness_params": {"f_max_n": 7.0}, "ingest_config": {"stiffness": {"f_max_n": 3.0}}}
    assert stiffness_params_from_attrs(both).f_max_n == 7.0


def test_recorded_thresholds_are_drawn(tmp_path: Path) -> None:
    path = write_dataset(
        tmp_path / "custom.zarr",
        [helix_episode(12, image_hw=None)],
        root_attrs={"stiffness": {"f_min_n": 1.5, "f_max_n": 4.0}},
    )
    out = tmp_path / "custom.rrd"
    assert viz(str(path), "--save", str(out)) == 0
    data = read_rrd(out)
    assert data[ent.F_MIN].temporal["Scalars:scalars"].stacked()[0, 0] == 1.5
    assert data[ent.F_MAX].temporal["Scalars:scalars"].stacked()[0, 0] == 4.0
    assert f"{ent.CAMERA}/rgb" not in data  # no camera array: no camera entity


def test_bad_input_is_one_line_and_nonzero(
    helix_dataset: tuple[Path, list], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert viz(str(helix_dataset[0]), "--episode", "7", "--save", str(tmp_path / "x.rrd")) == 2
    err = capsys.readouterr().err.strip()
    assert "episode 7 out of range" in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x.rrd").exists()
    assert viz(str(tmp_path / "missing.zarr"), "--save", str(tmp_path / "y.rrd")) == 2
    assert "no such dataset or recording" in capsys.readouterr().err


def test_without_a_display_the_viewer_is_not_spawned(
    helix_dataset: tuple[Path, list], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert viz(str(helix_dataset[0])) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--save" in err and "--serve" in err


def test_bad_option_values_are_config_errors(
    helix_dataset: tuple[Path, list], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert viz(str(helix_dataset[0]), "--force-scale", "0", "--save", str(tmp_path / "x.rrd")) == 2
    assert "force_scale_m_per_n: expected > 0, got 0.0" in capsys.readouterr().err
    assert viz(str(helix_dataset[0]), "--jpeg-quality", "101", "--save", str(tmp_path / "x.rrd")) == 2
    assert "jpeg_quality: expected an integer 0-100 (0: raw frames), got 101" in capsys.readouterr().err


def test_jpeg_frames_decode_back_to_the_dataset(tmp_path: Path) -> None:
    """By default the frames go in as JPEG: each decodes to its stored frame within JPEG's error, and is small."""
    from irdp_data.images import decode_jpeg_or_png

    ep = helix_episode(30, image_hw=None)
    ep["camera0_rgb"] = camera_like_frames(30, (96, 128))
    path = write_dataset(tmp_path / "cam.zarr", [ep])
    sizes = {}
    for quality in ("90", "0"):
        out = tmp_path / f"q{quality}.rrd"
        assert viz(str(path), "--jpeg-quality", quality, "--save", str(out)) == 0
        sizes[quality] = out.stat().st_size
    data = read_rrd(tmp_path / "q90.rrd")
    column = data[f"{ent.CAMERA}/rgb"].temporal["EncodedImage:blob"]
    assert data[f"{ent.CAMERA}/rgb"].static["EncodedImage:media_type"] == ["image/jpeg"]
    assert column.n_rows == 30
    np.testing.assert_array_equal(column.times[ent.TIME], seconds_to_ns(ep["timestamp"]))
    for blob, frame in zip(column.values, ep["camera0_rgb"]):
        decoded = decode_jpeg_or_png(bytes(np.asarray(blob, np.uint8)))
        assert decoded.shape == frame.shape
        err = np.abs(decoded.astype(np.int16) - frame)
        assert err.mean() < 2.0 and np.percentile(err, 99) < 40  # JPEG q90: small on average, ringing at edges
    shifted = decode_jpeg_or_png(bytes(np.asarray(column.values[0], np.uint8)))
    assert np.abs(shifted.astype(np.int16) - ep["camera0_rgb"][-1]).mean() > 5  # frames are told apart
    jpeg_bytes = sum(len(blob) for blob in column.values)
    assert jpeg_bytes < ep["camera0_rgb"].nbytes / 8 and sizes["90"] < sizes["0"]
