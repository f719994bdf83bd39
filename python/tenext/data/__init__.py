"""LiDAR data: readers for SemanticKITTI / RELLIS-3D / plain layouts, label maps, batching, augmentation."""

from __future__ import annotations

from tenext.data.augment import Augment
from tenext.data.collate import Batch, collate
from tenext.data.datasets import LidarScans, Scan, ScanRecord, crop_scan, find_scans, read_split
from tenext.data.io import ScanFileError, read_kitti_bin, read_label
from tenext.data.labels import IGNORE, LabelMap, available_label_maps, load_label_map

__all__ = ["IGNORE", "Augment", "Batch", "LabelMap", "LidarScans", "Scan", "ScanFileError", "ScanRecord",
           "available_label_maps", "collate", "crop_scan", "find_scans", "load_label_map", "read_kitti_bin", "read_label",
           "read_split"]
