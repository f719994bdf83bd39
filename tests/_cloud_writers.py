"""Test fixtures in every input format, written with the formats' own third-party writers, never ours.

pypcd4 (PCD ascii / binary / binary_compressed), plyfile (PLY ascii / binary), laspy + lazrs (LAS / LAZ),
numpy (.npy / .npz) and rosbags (ROS 1 .bag, ROS 2 sqlite3 and mcap bags with PointCloud2 and /tf_static).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_FLOAT32, _FLOAT64 = 7, 8


def write_pcd(path: Path, xyz: np.ndarray, encoding: str) -> Path:
    """x, y, z, intensity float32 PCD in ``encoding`` (ascii, binary, binary_compressed)."""
    from pypcd4 import Encoding, PointCloud

    xyzi = np.hstack([xyz, np.zeros((xyz.shape[0], 1))]).astype(np.float32)
    PointCloud.from_xyzi_points(xyzi).save(path, encoding={"ascii": Encoding.ASCII, "binary": Encoding.BINARY,
                                                           "binary_compressed": Encoding.BINARY_COMPRESSED}[encoding])
    return path


def write_ply(path: Path, xyz: np.ndarray, text: bool) -> Path:
    """A PLY with float32 x, y, z vertices (ascii when ``text``)."""
    from plyfile import PlyData, PlyElement

    v = np.empty(xyz.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    PlyData([PlyElement.describe(v, "vertex")], text=text).write(str(path))
    return path


def write_las(path: Path, xyz: np.ndarray) -> Path:
    """LAS (or LAZ, by suffix) with 1 mm scale; ``xyz`` should already be on the 1 mm grid."""
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([0.0, 0.0, 0.0])
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(path))
    return path


def pointcloud2(typestore, xyz: np.ndarray, *, order: tuple[str, ...] = ("x", "y", "z", "intensity"),  # noqa: ANN001
                dtype: str = "<f4", point_step: int | None = None, height: int = 1, row_pad: int = 0,
                bigendian: bool = False, frame_id: str = "velodyne", fields: tuple[str, ...] | None = None, ros1: bool = False):
    """A ``sensor_msgs/PointCloud2`` built field by field at explicit offsets (any order, padding, organized)."""
    ts = typestore.types
    names = fields if fields is not None else order
    size = np.dtype(dtype).itemsize
    offsets = {name: k * size for k, name in enumerate(names)}
    step = point_step or size * len(names)
    n = xyz.shape[0]
    width = n // height
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "intensity": np.zeros(n)}
    rec = np.zeros(n, dtype={"names": list(names), "formats": [dtype] * len(names),
                             "offsets": [offsets[k] for k in names], "itemsize": step})
    for name in names:
        rec[name] = cols.get(name, np.zeros(n))
    rows = rec.view(np.uint8).reshape(height, width * step)
    data = np.hstack([rows, np.zeros((height, row_pad), dtype=np.uint8)]).reshape(-1)
    datatype = _FLOAT32 if size == 4 else _FLOAT64
    pf = [ts["sensor_msgs/msg/PointField"](name=k, offset=offsets[k], datatype=datatype, count=1) for k in names]
    stamp = ts["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    header = (ts["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id) if ros1
              else ts["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id))
    return ts["sensor_msgs/msg/PointCloud2"](header=header, height=height, width=width, fields=pf, is_bigendian=bigendian,
                                             point_step=step, row_step=width * step + row_pad, data=data, is_dense=False)


def _tf_static(typestore, parent: str, child: str, translation: tuple[float, float, float], yaw: float, ros1: bool):  # noqa: ANN001, ANN202
    ts = typestore.types
    stamp = ts["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    header = (ts["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=parent) if ros1
              else ts["std_msgs/msg/Header"](stamp=stamp, frame_id=parent))
    t = ts["geometry_msgs/msg/Transform"](
        translation=ts["geometry_msgs/msg/Vector3"](x=translation[0], y=translation[1], z=translation[2]),
        rotation=ts["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))))
    stamped = ts["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=child, transform=t)
    return ts["tf2_msgs/msg/TFMessage"](transforms=[stamped])


def write_bag(path: Path, clouds: list, *, kind: str, topic: str = "/points",  # noqa: ANN001
              tf: tuple[str, str, tuple[float, float, float], float] | None = None) -> Path:
    """A bag of ``kind`` ``ros1`` (``path`` is the .bag), ``sqlite3`` or ``mcap`` (``path`` is the folder).

    ``clouds`` are callables ``typestore -> PointCloud2`` (so one description serves ROS 1 and 2);
    ``tf`` = (parent, child, translation, yaw) adds one ``/tf_static`` message.
    """
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1 and "tf2_msgs/msg/TFMessage" not in typestore.types:  # the noetic store lacks tf2_msgs; bags embed it
        from rosbags.typesys import get_types_from_msg

        typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        ser = typestore.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        ser = typestore.serialize_cdr
    with writer:
        if tf is not None:
            conn = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=typestore)
            writer.write(conn, 1, ser(_tf_static(typestore, *tf, ros1=ros1), "tf2_msgs/msg/TFMessage"))
        conn = writer.add_connection(topic, "sensor_msgs/msg/PointCloud2", typestore=typestore)
        for i, make in enumerate(clouds):
            writer.write(conn, 10 + i, ser(make(typestore, ros1), "sensor_msgs/msg/PointCloud2"))
    return path
