"""Finding labelled scans in the layouts users have, and loading them as binary-labelled points.

Layouts (`find_scans` detects them):

- SemanticKITTI: ``sequences/SS/velodyne/FFFFFF.bin`` with ``sequences/SS/labels/FFFFFF.label``;
- RELLIS-3D: ``SSSSS/os1_cloud_node_kitti_bin/FFFFFF.bin`` with
  ``SSSSS/os1_cloud_node_semantickitti_label_id/FFFFFF.label`` (no-return (0,0,0) points dropped);
- a plain folder (or a list) of ``.bin`` files, each with an optional ``.label`` beside it; folders
  named ``seqSS_FFFFFF_<source>`` (the flat layout of shared real data) give their sequence id;
- a split YAML ``{train: [files...], val: [...], test: [...]}`` (paths relative to the YAML).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tenext._yaml import read_yaml_mapping
from tenext.data.io import ScanFileError, read_kitti_bin, read_label
from tenext.data.labels import LabelMap, load_label_map

__all__ = ["LidarScans", "Scan", "ScanRecord", "crop_scan", "find_scans", "read_split"]

_SEQ_PREFIX = re.compile(r"^seq(\d+)[_-]")


@dataclass(frozen=True)
class ScanRecord:
    """Where one scan lives: its ``.bin``, its ``.label`` (or None), sequence, frame, layout and dataset.

    ``dataset`` is ``"rellis"`` for the RELLIS-3D layout or any folder below one whose name contains
    "rellis", else ``"semantickitti"``; it picks the default label map and whether (0,0,0) no-returns
    are dropped.
    """

    bin_path: Path
    label_path: Path | None
    sequence: str
    frame: str
    layout: str
    dataset: str = "semantickitti"

    @property
    def drops_zeros(self) -> bool:
        """Whether (0,0,0) no-returns are dropped (RELLIS-3D's organized Ouster clouds)."""
        return self.dataset == "rellis"


@dataclass
class Scan:
    """Points ``(N, 4)`` float32 and binary labels ``(N,)`` int8 (1 / 0 / -1 ignored), or None."""

    points: np.ndarray
    labels: np.ndarray | None
    record: ScanRecord


def _record_for_bin(bin_path: Path, layout: str) -> ScanRecord:
    frame = bin_path.stem
    if layout == "semantickitti":
        seq = bin_path.parent.parent.name
        label = bin_path.parent.parent / "labels" / f"{frame}.label"
    elif layout == "rellis":
        seq = bin_path.parent.parent.name
        label = bin_path.parent.parent / "os1_cloud_node_semantickitti_label_id" / f"{frame}.label"
    else:
        m = _SEQ_PREFIX.match(bin_path.parent.name)
        seq = m.group(1) if m else bin_path.parent.name
        label = bin_path.with_suffix(".label")
    rellis = layout == "rellis" or any("rellis" in part.lower() for part in bin_path.parent.parts)
    dataset = "rellis" if rellis else "semantickitti"
    return ScanRecord(bin_path, label if label.is_file() else None, seq, frame, layout, dataset)


def _layout_of(bin_path: Path) -> str:
    parent = bin_path.parent.name
    if parent == "velodyne":
        return "semantickitti"
    if parent == "os1_cloud_node_kitti_bin":
        return "rellis"
    return "folder"


def find_scans(inputs: str | Path | Sequence[str | Path]) -> list[ScanRecord]:
    """All scans under the given files / folders (recursively), sorted by path.

    Raises ``ScanFileError`` for a path that does not exist or a folder without any ``.bin``.
    """
    items = [inputs] if isinstance(inputs, str | Path) else list(inputs)
    records: list[ScanRecord] = []
    for item in items:
        p = Path(item)
        if p.suffix in (".yaml", ".yml") and p.is_file():
            for split in read_split(p).values():
                records.extend(split)
            continue
        if p.is_file():
            records.append(_record_for_bin(p, _layout_of(p)))
        elif p.is_dir():
            bins = sorted(q for q in p.rglob("*.bin") if q.is_file())
            if not bins:
                raise ScanFileError(f"{p}: no .bin scans in this folder")
            records.extend(_record_for_bin(b, _layout_of(b)) for b in bins)
        else:
            raise ScanFileError(f"{p}: no such file or folder")
    return records


def read_split(path: str | Path) -> dict[str, list[ScanRecord]]:
    """Read a split YAML ``{split_name: [bin paths relative to the YAML]}``."""
    p = Path(path)
    expected = "a mapping from split names to lists of .bin paths"
    doc = read_yaml_mapping(p, ScanFileError, "split file", expected)
    if not all(isinstance(v, list) for v in doc.values()):
        raise ScanFileError(f"{p}: expected a mapping from split names to lists of .bin paths")
    out = {}
    for name, files in doc.items():
        recs = []
        for f in files:
            b = (p.parent / str(f)).resolve()
            if not b.is_file():
                raise ScanFileError(f"{p}: split {name!r} lists {f}, which does not exist")
            recs.append(_record_for_bin(b, _layout_of(b)))
        out[str(name)] = recs
    return out


class LidarScans:
    """A sequence of scans with binary labels, for training, evaluation and inference.

    Args:
        records: from `find_scans` / `read_split`.
        label_map: a `LabelMap`, a shipped name, or a YAML path; by default chosen per scan from
            its `ScanRecord.dataset` (``rellis`` or ``semantickitti``).
        require_labels: raise if a scan has no ``.label``.
    """

    def __init__(self, records: Sequence[ScanRecord], label_map: LabelMap | str | None = None,
                 require_labels: bool = False) -> None:
        self.records = list(records)
        self._fixed = load_label_map(label_map) if isinstance(label_map, str | Path) else label_map
        self._by_name: dict[str, LabelMap] = {}
        if require_labels:
            missing = [r.bin_path for r in self.records if r.label_path is None]
            if missing:
                raise ScanFileError(f"{missing[0]}: no .label file for this scan ({len(missing)} scans without labels)")

    def label_map_for(self, record: ScanRecord) -> LabelMap:
        """The label map used for ``record``."""
        if self._fixed is not None:
            return self._fixed
        name = record.dataset
        if name not in self._by_name:
            self._by_name[name] = load_label_map(name)
        return self._by_name[name]

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> Scan:
        rec = self.records[i]
        pts = read_kitti_bin(rec.bin_path)
        labels = None
        if rec.label_path is not None:
            raw = read_label(rec.label_path, pts.shape[0])
            labels = self.label_map_for(rec).binarize(raw)
        if rec.drops_zeros:
            keep = np.any(pts[:, :3] != 0.0, axis=1)
            pts = pts[keep]
            labels = labels[keep] if labels is not None else None
        bad = ~np.isfinite(pts[:, :3]).all(axis=1)
        if bad.any():
            raise ScanFileError(f"{rec.bin_path}: {int(bad.sum())} points have NaN/Inf coordinates")
        return Scan(pts, labels, rec)


def crop_scan(scan: Scan, crop_min: float, crop_max: float) -> Scan:
    """Keep points whose horizontal range lies in ``[crop_min, crop_max]`` (0 disables a bound)."""
    if crop_min <= 0 and crop_max <= 0:
        return scan
    r = np.hypot(scan.points[:, 0], scan.points[:, 1])
    keep = np.ones(r.shape[0], dtype=bool)
    if crop_min > 0:
        keep &= r >= crop_min
    if crop_max > 0:
        keep &= r <= crop_max
    return Scan(scan.points[keep], None if scan.labels is None else scan.labels[keep], scan.record)
