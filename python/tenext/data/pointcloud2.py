"""``sensor_msgs/PointCloud2`` decoding and ROS 1 / ROS 2 bag reading, without a ROS installation.

Decoding follows the message's own layout: fields are found by name and byte offset, any
``point_step`` and field order, FLOAT32 or FLOAT64 coordinates, rows padded to ``row_step``, and
organized clouds (height > 1) with NaN for missing returns are flattened row by row. Big-endian
clouds are rejected (every LiDAR driver we know publishes little-endian; guessing would silently
scramble coordinates).

Bags are read with the maintained ``rosbags`` library: a ``.bag`` file (ROS 1) or a ROS 2 bag folder
(``metadata.yaml`` with sqlite3 ``.db3`` or ``.mcap`` storage; a path to the storage file works too).
``/tf_static`` is read to move clouds into ``target_frame`` when asked.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tenext.data.io import ScanFileError

__all__ = ["BagCloud", "decode_pointcloud2", "is_bag", "read_bag_clouds", "static_transform"]

# sensor_msgs/PointField datatypes
_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_NAMES = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32", 7: "FLOAT32", 8: "FLOAT64"}


def decode_pointcloud2(msg: Any, where: str = "PointCloud2") -> np.ndarray:
    """x, y, z (and intensity when present, else 0) of a PointCloud2 as float64 ``(H*W, 4)``.

    ``msg`` needs the PointCloud2 attributes (``height, width, fields, is_bigendian, point_step,
    row_step, data``); fields need ``name, offset, datatype``. Raises `ScanFileError` naming
    ``where`` for big-endian data, missing x/y/z, non-float coordinates or a buffer shorter than
    the header promises.
    """
    if bool(msg.is_bigendian):
        raise ScanFileError(f"{where}: big-endian PointCloud2 is not supported (is_bigendian=true)")
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise ScanFileError(f"{where}: PointCloud2 has no {', '.join(missing)} field (fields: {', '.join(fields) or 'none'})")
    height, width, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.frombuffer(memoryview(msg.data).cast("B"), dtype=np.uint8)
    cols = ["x", "y", "z"] + (["intensity"] if "intensity" in fields else [])
    for name in cols:
        f = fields[name]
        if name in "xyz" and f.datatype not in (7, 8):
            raise ScanFileError(f"{where}: field {name} is {_NAMES.get(f.datatype, f.datatype)}, expected FLOAT32 or FLOAT64")
        if f.datatype not in _DTYPES:
            raise ScanFileError(f"{where}: field {name} has unknown datatype {f.datatype}")
        if int(f.offset) + np.dtype(_DTYPES[f.datatype]).itemsize > step:
            raise ScanFileError(f"{where}: field {name} at offset {f.offset} does not fit in point_step {step}")
    if width * step > row_step or data.size < row_step * (height - 1) + width * step:
        raise ScanFileError(f"{where}: {data.size} data bytes, but {height}x{width} points of {step} B "
                            f"(row_step {row_step}) need more: truncated message?")
    n = height * width
    out = np.zeros((n, 4), dtype=np.float64)
    if n == 0:
        return out
    rows = np.lib.stride_tricks.as_strided(data, shape=(height, width * step), strides=(row_step, 1), writeable=False)
    points = np.ascontiguousarray(rows).reshape(n, step)
    for j, name in enumerate(cols):
        f = fields[name]
        dt = np.dtype(_DTYPES[f.datatype]).newbyteorder("<")
        raw = np.ascontiguousarray(points[:, int(f.offset): int(f.offset) + dt.itemsize])
        out[:, j] = raw.view(dt).reshape(n)
    return out


def _bag_root(path: Path) -> Path:
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def is_bag(path: Path) -> bool:
    """Whether ``path`` is a ROS 1 ``.bag`` or a ROS 2 bag (folder with ``metadata.yaml``, or its storage file)."""
    root = _bag_root(path)
    return (root.is_file() and root.suffix == ".bag") or (root.is_dir() and (root / "metadata.yaml").is_file())


def _quat_matrix(t: Any) -> np.ndarray:
    q, p = t.rotation, t.translation
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    norm = np.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [float(p.x), float(p.y), float(p.z)]
    return m


def static_transform(edges: dict[tuple[str, str], np.ndarray], source: str, target: str) -> np.ndarray | None:
    """The 4x4 mapping points in ``source`` into ``target`` through a tree of (parent, child) -> T_parent_child.

    Returns None when the two frames are not connected.
    """
    src, dst = source.lstrip("/"), target.lstrip("/")
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), t in edges.items():
        graph.setdefault(child, []).append((parent, t))  # child -> parent: T_parent_child
        graph.setdefault(parent, []).append((child, np.linalg.inv(t)))
    best: dict[str, np.ndarray] = {src: np.eye(4)}
    queue = [src]
    while queue:
        frame = queue.pop(0)
        if frame == dst:
            return best[frame]
        for nxt, t in graph.get(frame, []):
            if nxt not in best:
                best[nxt] = t @ best[frame]
                queue.append(nxt)
    return None


@dataclass
class BagCloud:
    """One PointCloud2 message of a bag: its points, index, timestamp (ns) and frame."""

    points: np.ndarray
    index: int
    timestamp_ns: int
    frame_id: str


def read_bag_clouds(path: str | Path, topic: str | None, target_frame: str | None = None) -> Iterator[BagCloud]:
    """Every PointCloud2 on ``topic`` (the only one when None), optionally moved into ``target_frame``.

    Raises `ScanFileError` naming the bag when it cannot be opened, the topic is absent (the message
    lists the PointCloud2 topics there are), or ``target_frame`` is not connected through ``/tf_static``.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    root = _bag_root(Path(path))
    try:
        reader = AnyReader([root], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, FileNotFoundError, OSError, ValueError) as e:
        raise ScanFileError(f"{root}: cannot open as a ROS bag ({e})".splitlines()[0]) from None
    try:
        clouds = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/PointCloud2"]
        names = sorted({c.topic for c in clouds})
        if topic is None:
            if len(names) != 1:
                listed = ", ".join(names) or "none"
                raise ScanFileError(f"{root}: {len(names)} PointCloud2 topics ({listed}); pick one with --topic")
            topic = names[0]
        chosen = [c for c in clouds if c.topic == topic]
        if not chosen:
            raise ScanFileError(f"{root}: no PointCloud2 topic {topic!r} (PointCloud2 topics: {', '.join(names) or 'none'})")
        edges: dict[tuple[str, str], np.ndarray] = {}
        if target_frame is not None:
            tf_conns = [c for c in reader.connections if c.topic == "/tf_static"]
            for conn, _, raw in reader.messages(connections=tf_conns):
                for t in reader.deserialize(raw, conn.msgtype).transforms:
                    edges[(t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/"))] = _quat_matrix(t.transform)
        for i, (conn, ts, raw) in enumerate(reader.messages(connections=chosen)):
            msg = reader.deserialize(raw, conn.msgtype)
            where = f"{root} [{topic} #{i}]"
            pts = decode_pointcloud2(msg, where)
            frame = str(msg.header.frame_id)
            if target_frame is not None and frame.lstrip("/") != target_frame.lstrip("/"):
                t = static_transform(edges, frame, target_frame)
                if t is None:
                    raise ScanFileError(f"{where}: no /tf_static path from {frame!r} to {target_frame!r}")
                ok = np.isfinite(pts[:, :3]).all(axis=1)
                pts[ok, :3] = pts[ok, :3] @ t[:3, :3].T + t[:3, 3]
                frame = target_frame
            yield BagCloud(pts, i, int(ts), frame)
    finally:
        reader.close()
