"""`tenext.infer`: predict(), every input format against the .bin of the same points, outputs, bad input.

Fixtures are written with the formats' own libraries (tests/_cloud_writers.py). The network is the
shipped TE-NeXt on a small simulated scan, so "same probabilities" compares real network outputs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _cloud_writers import pointcloud2, write_bag, write_las, write_pcd, write_ply
from tenext import _core
from tenext.data.synthetic import Sensor, generate_scan
from tenext.infer import UNCLASSIFIED, NoPointsError, as_transform, main, predict, predict_scan
from tenext.models import GeometricBaseline, load_default


@pytest.fixture(scope="module")
def scan() -> np.ndarray:
    """A small simulated scan (about 14k points), x y z on a 1 mm grid (so LAS holds it exactly), float32."""
    pts, _ = generate_scan(7, Sensor(beams=32, columns=512))
    return (np.round(pts[:, :3].astype(np.float64), 3)).astype(np.float32)


@pytest.fixture(scope="module")
def model():  # noqa: ANN201
    return load_default()


def _bin(path: Path, xyz: np.ndarray) -> Path:
    np.hstack([xyz, np.zeros((xyz.shape[0], 1), np.float32)]).astype("<f4").tofile(path)
    return path


def _run(argv: list[str]) -> int:
    return main([*argv, "--quiet"])


# ---------------------------------------------------------------------------------------------- predict()


def test_predict_marks_what_it_did_not_classify(scan: np.ndarray, model) -> None:  # noqa: ANN001
    pts = np.vstack([scan, [[np.nan, 0, 0], [0, 0, 0], [np.inf, 1, 1], [60.0, 0, -1.7]]]).astype(np.float32)
    p = predict(pts, model, crop=(1.0, 45.0))
    assert p.dtype == np.float32 and p.shape == (pts.shape[0],)
    assert np.isnan(p[-4:]).all(), "non-finite, (0,0,0) and out-of-crop points get NaN"
    r = np.hypot(scan[:, 0], scan[:, 1])
    inside = (r >= 1) & (r <= 45)
    assert np.isfinite(p[:-4][inside]).all() and np.isnan(p[:-4][~inside]).all()
    assert ((p[:-4][inside] >= 0) & (p[:-4][inside] <= 1)).all()


def test_predict_extra_columns_and_float64_change_nothing(scan: np.ndarray, model) -> None:  # noqa: ANN001
    base = predict(scan, model)
    wide = np.hstack([scan.astype(np.float64), np.random.default_rng(0).random((scan.shape[0], 3))])
    np.testing.assert_array_equal(predict(wide, model), base)


def test_predict_threshold_gives_decisions(scan: np.ndarray, model) -> None:  # noqa: ANN001
    prob = predict(scan, model)
    dec = predict(scan, model, threshold=0.3)
    np.testing.assert_array_equal(dec, (prob >= 0.3).astype(np.float32))
    res = predict_scan(scan, model)
    assert res.threshold == pytest.approx(model.threshold)
    assert set(np.unique(res.labels).tolist()) <= {0, 1}
    assert {"voxelize", "maps", "forward", "slice"} <= set(res.timings_ms)


def test_transform_is_applied_first(scan: np.ndarray) -> None:
    g = GeometricBaseline()
    t6 = (0.4, -0.6, 1.2, 0.01, -0.02, 0.7)
    m = as_transform(t6)
    moved = scan.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_array_equal(predict(scan, g, transform=t6), predict(moved, g))
    np.testing.assert_array_equal(predict(scan, g, transform=m), predict(moved, g))
    # the 6-vector convention: R = Rz(yaw) Ry(pitch) Rx(roll)
    yaw_only = as_transform((0, 0, 0, 0, 0, np.pi / 2))
    np.testing.assert_allclose(yaw_only[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    with pytest.raises(ValueError, match="4x4"):
        as_transform(np.eye(3))
    with pytest.raises(ValueError, match="last row"):
        as_transform(np.ones((4, 4)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_core_screen_equals_the_numpy_screen(dtype: type) -> None:
    rng = np.random.default_rng(21)
    pts = rng.uniform(-50, 50, (20_000, 5)).astype(dtype)
    pts[::97, 1] = np.nan
    pts[3::101, 2] = np.inf
    pts[5::89, :3] = 0.0
    t = as_transform((1.0, -2.0, 0.5, 0.02, -0.01, 0.8))
    got_xyz, keep, n_nonfinite, n_zero, n_cropped, n_far, first_far = _core.screen_points(
        pts, bound=48.0, transform=t.tolist(), crop=(2.0, 45.0))
    xyz = pts[:, :3].astype(np.float64)
    finite = np.isfinite(xyz).all(axis=1)
    zero = finite & (xyz == 0).all(axis=1)
    moved = np.where(finite[:, None], xyz @ t[:3, :3].T + t[:3, 3], xyz)
    r = np.hypot(moved[:, 0], moved[:, 1])
    inside = (r >= 2.0) & (r <= 45.0)
    expect_keep = finite & ~zero & inside
    far = expect_keep & (np.abs(moved) > 48.0).any(axis=1)
    np.testing.assert_array_equal(keep, expect_keep)
    np.testing.assert_allclose(got_xyz, moved[expect_keep].astype(np.float32), rtol=0, atol=1e-5)
    assert (n_nonfinite, n_zero, n_cropped, n_far) == (int((~finite).sum()), int(zero.sum()),
                                                      int((finite & ~zero & ~inside).sum()), int(far.sum()))
    assert n_far > 0 and first_far == int(np.argmax(far))
    with pytest.raises(ValueError, match="crop"):
        _core.screen_points(pts, bound=48.0, crop=(5.0, 1.0))


@pytest.mark.parametrize(
    ("points", "error", "match"),
    [
        (np.zeros((5, 2), np.float32), ValueError, "shape"),
        (np.zeros((5, 3), np.int32), ValueError, "float"),
        (np.zeros((0, 3), np.float32), NoPointsError, "empty"),
        (np.full((5, 3), np.nan, np.float32), NoPointsError, "5 non-finite"),
        (np.array([[3e4, 0, 0], [1, 1, 0]], np.float32), OverflowError, "voxel-key range"),
    ],
)
def test_predict_bad_input(points: np.ndarray, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        predict(points, GeometricBaseline())


# ---------------------------------------------------------------------------------------------- formats


def _format_fixtures(tmp: Path, xyz: np.ndarray) -> dict[str, Path]:
    n = xyz.shape[0]
    out = {
        "pcd-ascii": write_pcd(tmp / "a.pcd", xyz, "ascii"),
        "pcd-binary": write_pcd(tmp / "b.pcd", xyz, "binary"),
        "pcd-compressed": write_pcd(tmp / "c.pcd", xyz, "binary_compressed"),
        "ply-ascii": write_ply(tmp / "a.ply", xyz, text=True),
        "ply-binary": write_ply(tmp / "b.ply", xyz, text=False),
        "las": write_las(tmp / "a.las", xyz.astype(np.float64)),
        "laz": write_las(tmp / "a.laz", xyz.astype(np.float64)),
    }
    np.save(tmp / "a.npy", xyz)
    np.save(tmp / "wide.npy", np.hstack([xyz.astype(np.float64), np.ones((n, 2))]))
    np.savez(tmp / "a.npz", points=xyz)
    out |= {"npy": tmp / "a.npy", "npy-float64-5col": tmp / "wide.npy", "npz": tmp / "a.npz"}
    cloud = lambda ts, ros1: pointcloud2(ts, xyz, ros1=ros1)  # noqa: E731
    out["ros1"] = write_bag(tmp / "a.bag", [cloud], kind="ros1")
    out["ros2-sqlite3"] = write_bag(tmp / "sq", [cloud], kind="sqlite3")
    out["ros2-mcap"] = write_bag(tmp / "mc", [cloud], kind="mcap")
    return out


def test_every_format_matches_the_bin(tmp_path: Path, scan: np.ndarray) -> None:
    xyz = scan
    src = tmp_path / "in"
    src.mkdir()
    assert _run([str(_bin(src / "ref.bin", xyz)), "--out", str(tmp_path / "ref"), "--no-viz"]) == 0
    ref = np.load(tmp_path / "ref" / "ref.npy")
    assert np.isfinite(ref).sum() > 0.9 * xyz.shape[0]
    for name, path in _format_fixtures(src, xyz).items():
        out = tmp_path / name
        assert _run([str(path), "--out", str(out), "--no-viz"]) == 0, name
        got = sorted(out.glob("*.npy"))
        assert len(got) == 1, (name, got)
        np.testing.assert_array_equal(np.load(got[0]), ref, err_msg=name)


def _variant(xyz: np.ndarray, **kw: object):  # noqa: ANN202
    return lambda ts, ros1: pointcloud2(ts, xyz, ros1=ros1, **kw)


@pytest.mark.parametrize(
    "variant",
    [
        {"order": ("z", "intensity", "x", "y")},
        {"point_step": 32},
        {"dtype": "<f8"},
        {"height": 4, "row_pad": 12},
        {"fields": ("x", "y", "z")},
    ],
    ids=["field-order", "point-step-32", "float64", "organized-row-padding", "no-intensity"],
)
def test_pointcloud2_layouts(tmp_path: Path, scan: np.ndarray, variant: dict) -> None:
    from tenext.data.formats import read_clouds

    xyz = scan[: (scan.shape[0] // 4) * 4].copy()
    xyz[::7] = np.nan  # an organized cloud marks missing returns with NaN
    bag = write_bag(tmp_path / "v", [_variant(xyz, **variant)], kind="sqlite3")
    (cloud,) = list(read_clouds(bag))
    np.testing.assert_array_equal(cloud.points[:, :3].astype(np.float32), xyz)
    g = GeometricBaseline()
    np.testing.assert_array_equal(predict(cloud.points, g), predict(xyz, g))


def test_bag_target_frame_from_tf_static(tmp_path: Path, scan: np.ndarray) -> None:
    from tenext.data.formats import read_clouds

    tf = ("base_link", "velodyne", (0.5, 0.0, 1.8), 0.3)
    for kind, path in (("ros1", tmp_path / "t.bag"), ("mcap", tmp_path / "t2")):
        bag = write_bag(path, [_variant(scan), _variant(scan)], kind=kind, tf=tf)
        clouds = list(read_clouds(bag, target_frame="base_link"))
        assert len(clouds) == 2 and clouds[0].frame_id == "base_link"
        c, s = np.cos(0.3), np.sin(0.3)
        expect = scan.astype(np.float64) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0.5, 0.0, 1.8]
        np.testing.assert_allclose(clouds[0].points[:, :3], expect, atol=1e-5)
    with pytest.raises(Exception, match="no /tf_static path"):
        list(read_clouds(bag, target_frame="map"))


# ---------------------------------------------------------------------------------------------- the CLI


def test_cli_outputs_and_ground_truth(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pts, classes = generate_scan(11, Sensor(beams=32, columns=512))
    seq = tmp_path / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    pts.astype("<f4").tofile(seq / "velodyne" / "000000.bin")
    classes.astype("<u4").tofile(seq / "labels" / "000000.label")
    out = tmp_path / "out"
    assert main([str(seq / "velodyne"), "--out", str(out), "--label-map", "synthetic"]) == 0
    printed = capsys.readouterr().out
    assert "F1" in printed and "mIoU" in printed and "voxelize" in printed
    files = {p.suffix for p in out.iterdir()}
    assert {".npy", ".label", ".ply", ".png", ".json"} <= files
    prob = np.load(out / "000000.npy")
    labels = np.fromfile(out / "000000.label", dtype="<u4")
    assert labels.shape == prob.shape == (pts.shape[0],)
    assert set(np.unique(labels).tolist()) <= {0, 1, UNCLASSIFIED}
    np.testing.assert_array_equal(labels == UNCLASSIFIED, np.isnan(prob))
    summary = json.loads((out / "summary.json").read_text())
    assert 0.5 < summary["metrics"]["f1"] <= 1.0
    np.testing.assert_array_equal(prob, predict(pts, load_default()))  # labels given: no crop
    from plyfile import PlyData

    ply = PlyData.read(str(out / "000000.ply"))["vertex"]
    assert ply.count == pts.shape[0] and {"red", "green", "blue"} <= set(ply.data.dtype.names)
    # our own .label output reads back as ground truth through the binary label map
    again = tmp_path / "again"
    assert main([str(seq / "velodyne" / "000000.bin"), "--labels", str(out / "000000.label"), "--label-map", "binary",
                 "--out", str(again), "--no-viz"]) == 0
    assert json.loads((again / "summary.json").read_text())["metrics"]["f1"] == pytest.approx(1.0)


def test_cli_default_crop_without_labels(tmp_path: Path, scan: np.ndarray) -> None:
    _bin(tmp_path / "s.bin", scan)
    assert _run([str(tmp_path / "s.bin"), "--out", str(tmp_path / "o"), "--no-viz"]) == 0
    prob = np.load(tmp_path / "o" / "s.npy")
    r = np.hypot(scan[:, 0], scan[:, 1])
    assert np.isnan(prob[r < 1.0]).all() and np.isnan(prob[r > 45.0]).all()
    assert np.isfinite(prob[(r >= 1.0) & (r <= 45.0)]).all()


def test_cli_demo(tmp_path: Path) -> None:
    assert _run(["--demo", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "demo.png").stat().st_size > 10_000 and (tmp_path / "demo.ply").is_file()


def _bad_files(tmp: Path, xyz: np.ndarray) -> dict[str, tuple[Path, str]]:
    (tmp / "empty.bin").write_bytes(b"")
    (tmp / "odd.bin").write_bytes(b"\0" * 17)
    nan = np.full((100, 4), np.nan, np.float32)
    nan.tofile(tmp / "allnan.bin")
    huge = np.hstack([xyz, np.zeros((xyz.shape[0], 1), np.float32)])
    huge[:, 0] += 1e5
    huge.tofile(tmp / "huge.bin")
    no_xyz = write_bag(tmp / "noxyz", [_variant(xyz, fields=("y", "z"))], kind="sqlite3")
    big = write_bag(tmp / "big", [_variant(xyz, bigendian=True)], kind="sqlite3")
    return {
        "missing": (tmp / "missing.bin", "no such file"),
        "empty": (tmp / "empty.bin", "empty file"),
        "odd-size": (tmp / "odd.bin", "not a multiple of 16"),
        "all-nan": (tmp / "allnan.bin", "no point to classify"),
        "huge": (tmp / "huge.bin", "voxel-key range"),
        "no-xyz": (no_xyz, "no x field"),
        "big-endian": (big, "big-endian"),
    }


def test_cli_bad_inputs_each_named_and_nothing_written(tmp_path: Path, scan: np.ndarray,
                                                       capsys: pytest.CaptureFixture) -> None:
    for name, (path, message) in _bad_files(tmp_path, scan).items():
        out = tmp_path / f"out-{name}"
        extra = ["--no-crop"] if name == "huge" else []
        assert _run([str(path), "--out", str(out), *extra]) == 2, name
        err = capsys.readouterr().err
        assert message in err and str(path) in err, (name, err)
        leftovers = [p for p in out.rglob("*") if p.is_file()] if out.exists() else []
        assert leftovers == [], (name, leftovers)


def test_cli_bag_without_the_topic(tmp_path: Path, scan: np.ndarray, capsys: pytest.CaptureFixture) -> None:
    bag = write_bag(tmp_path / "b.bag", [_variant(scan)], kind="ros1", topic="/velodyne_points")
    assert _run([str(bag), "--topic", "/nope", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no PointCloud2 topic '/nope'" in err and "/velodyne_points" in err and str(bag) in err


def test_cli_nan_points_are_counted(tmp_path: Path, scan: np.ndarray, capsys: pytest.CaptureFixture) -> None:
    pts = np.hstack([scan, np.zeros((scan.shape[0], 1), np.float32)])
    pts[:37, 1] = np.nan
    pts.tofile(tmp_path / "n.bin")
    assert _run([str(tmp_path / "n.bin"), "--out", str(tmp_path / "o"), "--no-viz", "--model", "geometric"]) == 0
    err = capsys.readouterr().err
    assert "37 of" in err and "NaN/Inf" in err
    assert np.isnan(np.load(tmp_path / "o" / "n.npy")[:37]).all()


def test_cli_one_bad_file_in_a_batch(tmp_path: Path, scan: np.ndarray, capsys: pytest.CaptureFixture) -> None:
    src = tmp_path / "in"
    src.mkdir()
    for k in range(3):
        _bin(src / f"{k:06d}.bin", scan + k)
    (src / "000001.bin").write_bytes(b"\0" * 20)
    args = [str(src), "--no-viz", "--model", "geometric"]
    assert _run([*args, "--out", str(tmp_path / "o")]) == 1
    assert "000001.bin" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "o").glob("*.npy")) == ["000000.npy", "000002.npy"]
    assert _run([*args, "--out", str(tmp_path / "ff"), "--fail-fast"]) == 1
    assert sorted(p.name for p in (tmp_path / "ff").glob("*.npy")) == ["000000.npy"]


def test_cli_write_failure_leaves_no_partial_file(tmp_path: Path, scan: np.ndarray, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture) -> None:
    from plyfile import PlyData

    def full_disk(self, stream) -> None:  # noqa: ANN001
        Path(stream).write_bytes(b"ply\nformat binary_little_endian 1.0\n")  # a partial write ...
        raise OSError(28, "No space left on device")  # ... then the disk is full

    monkeypatch.setattr(PlyData, "write", full_disk)
    _bin(tmp_path / "s.bin", scan)
    out = tmp_path / "o"
    assert _run([str(tmp_path / "s.bin"), "--out", str(out), "--model", "geometric"]) == 2
    assert "No space left" in capsys.readouterr().err
    names = sorted(p.name for p in out.iterdir())
    assert "s.ply" not in names and not any(n.startswith(".") for n in names), names


def test_cli_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main([]) == 2
    assert "--demo" in capsys.readouterr().err
    assert main(["--demo", "--transform", "1", "2", "3", "--out", str(tmp_path)]) == 2
    assert "--transform" in capsys.readouterr().err
    assert main(["--demo", "--weights", str(tmp_path / "nope.pt"), "--out", str(tmp_path)]) == 2
    assert "nope.pt" in capsys.readouterr().err
    assert main([str(tmp_path / "*.pcd"), "--out", str(tmp_path)]) == 2
    assert "no file matches" in capsys.readouterr().err


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("edit", [("COUNT 1 1 1 1", "COUNT 1 99999999 1 1"), ("POINTS 50", "POINTS 500000000"),
                                  ("SIZE 4 4 4 4", "SIZE 4 3 4 4")])
def test_corrupted_pcd_header_is_rejected_before_allocation(tmp_path: Path, encoding: str, edit: tuple[str, str]) -> None:
    """A huge COUNT once made pypcd4 allocate gigabytes (fuzzing); sizes are checked against the file first."""
    import resource

    from tenext.data.formats import read_cloud_file
    from tenext.data.io import ScanFileError

    path = write_pcd(tmp_path / "c.pcd", np.random.default_rng(0).uniform(-5, 5, (50, 3)), encoding)
    raw = path.read_bytes()
    assert edit[0].encode() in raw, raw[:300]
    path.write_bytes(raw.replace(edit[0].encode(), edit[1].encode(), 1))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ScanFileError, match=r"c\.pcd: corrupted PCD header"):
        read_cloud_file(path)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 100 * 1024  # KiB


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("count", ["-1", "900000000", "x"])
def test_corrupted_ply_counts_are_rejected_before_reading(tmp_path: Path, text: bool, count: str) -> None:
    """``element vertex -1`` once killed the interpreter with SIGFPE inside plyfile (fuzzing)."""
    from tenext.data.formats import read_cloud_file
    from tenext.data.io import ScanFileError

    path = write_ply(tmp_path / "c.ply", np.random.default_rng(0).uniform(-5, 5, (40, 3)), text)
    raw = path.read_bytes()
    assert b"element vertex 40" in raw
    path.write_bytes(raw.replace(b"element vertex 40", b"element vertex " + count.encode(), 1))
    with pytest.raises(ScanFileError, match=r"c\.ply: corrupted PLY header"):
        read_cloud_file(path)
