"""Data layer: label maps, readers with clear errors, layouts, collation and augmentation."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from tenext.data import (
    Augment,
    LidarScans,
    ScanFileError,
    available_label_maps,
    collate,
    find_scans,
    load_label_map,
    read_kitti_bin,
    read_label,
    read_split,
)


def write_scan(path: Path, pts: np.ndarray, labels: np.ndarray | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pts.astype("<f4").tofile(path)
    if labels is not None:
        labels.astype("<u4").tofile(path.with_suffix(".label"))
    return path


def test_shipped_label_maps_follow_design_tables() -> None:
    assert {"semantickitti", "rellis", "binary", "synthetic"} <= set(available_label_maps())
    kitti = load_label_map("semantickitti")
    raw = np.array([40, 44, 48, 49, 60, 72, 0, 1, 52, 99, 50, 70, 10], dtype=np.uint32)
    assert kitti.binarize(raw).tolist() == [1, 1, 1, 1, 1, 1, -1, -1, 0, 0, 0, 0, 0]
    # instance ids live in the upper 16 bits and must not change the class
    assert kitti.binarize(np.array([(7 << 16) | 40], dtype=np.uint32)).tolist() == [1]
    rellis = load_label_map("rellis")
    raw = np.array([1, 3, 10, 23, 31, 33, 0, 7, 4, 5, 6, 8, 9, 12, 15, 17, 18, 19, 27, 34])
    assert rellis.binarize(raw).tolist() == [1] * 6 + [-1] * 2 + [0] * 12


def test_user_label_map_and_its_errors(tmp_path: Path) -> None:
    good = tmp_path / "mine.yaml"
    good.write_text("traversable: [5]\nignore: [9]\n")
    assert load_label_map(good).binarize(np.array([5, 9, 3])).tolist() == [1, -1, 0]
    bad = tmp_path / "bad.yaml"
    bad.write_text("traversable: [5]\nignroe: [9]\n")
    with pytest.raises(ValueError, match="unknown keys"):
        load_label_map(bad)
    both = tmp_path / "both.yaml"
    both.write_text("traversable: [5]\nignore: [5]\n")
    with pytest.raises(ValueError, match="both traversable and ignored"):
        load_label_map(both)
    with pytest.raises(ValueError, match="unknown label map"):
        load_label_map("nope")


def test_reader_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ScanFileError, match="no such file"):
        read_kitti_bin(tmp_path / "missing.bin")
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(ScanFileError, match="empty.bin: empty file"):
        read_kitti_bin(empty)
    trunc = tmp_path / "trunc.bin"
    trunc.write_bytes(b"\0" * 20)
    with pytest.raises(ScanFileError, match="trunc.bin: size 20 B is not a multiple of 16"):
        read_kitti_bin(trunc)
    p = write_scan(tmp_path / "a.bin", np.ones((3, 4)), np.zeros(2))
    with pytest.raises(ScanFileError, match="2 labels for 3 points"):
        read_label(p.with_suffix(".label"), 3)


def test_layouts_are_detected(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20, 4)).astype(np.float32)
    write_scan(tmp_path / "kitti/sequences/08/velodyne/000001.bin", pts)
    (tmp_path / "kitti/sequences/08/labels").mkdir()
    np.full(20, 40, "<u4").tofile(tmp_path / "kitti/sequences/08/labels/000001.label")
    zeros = pts.copy()
    zeros[:5, :3] = 0.0
    write_scan(tmp_path / "rellis/00003/os1_cloud_node_kitti_bin/000007.bin", zeros)
    (tmp_path / "rellis/00003/os1_cloud_node_semantickitti_label_id").mkdir()
    np.full(20, 3, "<u4").tofile(tmp_path / "rellis/00003/os1_cloud_node_semantickitti_label_id/000007.label")
    write_scan(tmp_path / "flat/seq05_000000_x/000000.bin", pts, np.full(20, 72))
    recs = {r.layout: r for r in find_scans(tmp_path)}
    assert (recs["semantickitti"].sequence, recs["semantickitti"].frame) == ("08", "000001")
    assert (recs["rellis"].sequence, recs["rellis"].dataset) == ("00003", "rellis")
    assert recs["folder"].sequence == "05"
    ds = LidarScans(list(recs.values()))
    by_layout = {ds[i].record.layout: ds[i] for i in range(len(ds))}
    assert by_layout["rellis"].points.shape == (15, 4)  # no-returns dropped, labels kept aligned
    assert by_layout["rellis"].labels.tolist() == [1] * 15  # grass under the rellis map
    assert by_layout["semantickitti"].labels.tolist() == [1] * 20
    split = tmp_path / "split.yaml"
    split.write_text("train: [flat/seq05_000000_x/000000.bin]\nval: [kitti/sequences/08/velodyne/000001.bin]\n")
    s = read_split(split)
    assert [r.sequence for r in s["train"]] == ["05"] and [r.sequence for r in s["val"]] == ["08"]
    split.write_text("train: [nope.bin]\n")
    with pytest.raises(ScanFileError, match="nope.bin, which does not exist"):
        read_split(split)
    with pytest.raises(ScanFileError, match="no .bin scans"):
        find_scans(tmp_path / "kitti/sequences/08/labels")


def test_collate_batches_scans_and_keeps_point_labels(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    a = write_scan(tmp_path / "a/000000.bin", rng.uniform(-5, 5, (300, 4)), np.full(300, 40))
    b = write_scan(tmp_path / "b/000000.bin", rng.uniform(-5, 5, (200, 4)), np.full(200, 50))
    ds = LidarScans(find_scans([a, b]))
    batch = collate([ds[0], ds[1]], voxel_size=0.5)
    assert batch.labels.tolist() == [1] * 300 + [0] * 200
    assert set(batch.input.coords[:, 0].tolist()) == {0, 1}
    assert batch.input.to_points().shape == (500, 1)


def test_augment_is_off_by_default_and_changes_points_when_on() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100, 4)).astype(np.float32)
    assert Augment()(pts, rng) is pts
    out = Augment(yaw=True, flip=True, scale=0.1, jitter=0.01)(pts, np.random.default_rng(3))
    assert out.shape == pts.shape and not np.allclose(out[:, :3], pts[:, :3])
    np.testing.assert_array_equal(out[:, 3], pts[:, 3])
    r_in, r_out = np.linalg.norm(pts[:, :2], axis=1), np.linalg.norm(out[:, :2], axis=1)
    assert np.all(np.abs(r_out / r_in - np.median(r_out / r_in)) < 0.05)  # rotation/flip keep radii up to jitter


def shared_real() -> Path:
    root = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
    if not root.exists():
        if os.environ.get("TENEXT_REQUIRE_SHARED") == "1":
            pytest.fail(f"{root} is required (TENEXT_REQUIRE_SHARED=1) but absent")
        pytest.skip("../shared/data/real is absent")
    return root


def test_shared_real_scans_load_with_the_right_label_maps() -> None:
    root = shared_real()
    ds = LidarScans(find_scans(root))
    assert len(ds) >= 12
    seen = set()
    for i in range(len(ds)):
        s = ds[i]
        seen.add(s.record.dataset)
        assert np.isfinite(s.points).all()
        if s.labels is not None:
            frac = float((s.labels == 1).mean())
            assert 0.05 < frac < 0.95 or s.points.shape[0] < 100, (s.record.bin_path, frac)
        if s.record.dataset == "rellis":
            assert not np.any(np.all(s.points[:, :3] == 0, axis=1))
    assert seen == {"rellis", "semantickitti"}
    assert isinstance(collate([ds[0]]).input.feats, torch.Tensor)
