"""LiDAR data: readers for SemanticKITTI / RELLIS-3D / plain layouts, label maps, batching, augmentation.

Names load on first use, so the simulator and the readers import without torch (only `collate`
and `Batch` need it).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["IGNORE", "Augment", "Batch", "LabelMap", "LidarScans", "Scan", "ScanFileError", "ScanRecord",
           "available_label_maps", "collate", "crop_scan", "find_scans", "load_label_map", "read_kitti_bin", "read_label",
           "read_split"]

_WHERE = {
    "Augment": "augment", "Batch": "collate", "collate": "collate", "LidarScans": "datasets", "Scan": "datasets",
    "ScanRecord": "datasets", "crop_scan": "datasets", "find_scans": "datasets", "read_split": "datasets",
    "ScanFileError": "io", "read_kitti_bin": "io", "read_label": "io", "IGNORE": "labels", "LabelMap": "labels",
    "available_label_maps": "labels", "load_label_map": "labels",
}


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'tenext.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"tenext.data.{_WHERE[name]}"), name)
    globals()[name] = value
    return value
