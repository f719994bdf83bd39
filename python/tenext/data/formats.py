"""Point clouds in the formats robotics users have, each read with a maintained library.

=================  ==========================================================================
``.bin``           KITTI float32 x, y, z, intensity (`tenext.data.io.read_kitti_bin`)
``.npy`` ``.npz``  an ``(N, 3+)`` float array (``.npz``: key ``points``, else ``xyz``, else the only array)
``.pcd``           ascii, binary and binary_compressed, via ``pypcd4``
``.ply``           ascii or binary vertex x, y, z, via ``plyfile``
``.las`` ``.laz``  via ``laspy`` (``lazrs`` decompresses ``.laz``); scaled coordinates
``.bag`` / folder  ROS 1 / ROS 2 bags, PointCloud2 on a topic (`tenext.data.pointcloud2`)
=================  ==========================================================================

`read_clouds` yields one `Cloud` per scan: a bag holds many. Every failure is a `ScanFileError`
whose message starts with the file's path.
"""

from __future__ import annotations

import glob
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tenext.data.io import ScanFileError, read_kitti_bin
from tenext.data.pointcloud2 import is_bag, read_bag_clouds

__all__ = ["FILE_SUFFIXES", "Cloud", "expand_inputs", "read_cloud_file", "read_clouds"]

FILE_SUFFIXES = (".bin", ".npy", ".npz", ".pcd", ".ply", ".las", ".laz", ".bag")


@dataclass
class Cloud:
    """One scan: points ``(N, 3+)`` (float32 or float64; column 3, when present, is intensity), where it came from."""

    points: np.ndarray
    path: Path
    name: str
    """Output stem: the file's stem, plus ``_NNNNNN`` for the message index inside a bag."""
    frame_id: str = ""


def _npy(path: Path) -> np.ndarray:
    try:
        obj = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - a malformed header raises ValueError, SyntaxError, TokenError, ...
        raise ScanFileError(f"{path}: not a readable NumPy file ({type(e).__name__}: {e})".splitlines()[0]) from None
    if isinstance(obj, np.lib.npyio.NpzFile):
        with obj:
            keys = list(obj.keys())
            key = next((k for k in ("points", "xyz") if k in keys), keys[0] if len(keys) == 1 else None)
            if key is None:
                raise ScanFileError(f"{path}: .npz has arrays {keys}; expected one named 'points' or 'xyz'")
            obj = obj[key]
    return obj


_PCD_MAX_RECORD = 1 << 20
"""Bytes per PCD point at most (real descriptors: VFH is 308 floats, 1.2 kB)."""


def _check_pcd_header(path: Path) -> None:
    """Validate a PCD header's sizes against the file before pypcd4 allocates anything from them.

    pypcd4 trusts ``COUNT``, ``SIZE`` and ``POINTS``: a corrupted count made it allocate gigabytes
    (found by fuzzing). The text header is parsed here, and the body that ``POINTS`` records of the
    declared layout need must fit in the file (binary), its compressed block (binary_compressed, whose
    size fields are checked too), or at two bytes per value (ascii).
    """
    import struct

    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(1 << 16)
    fields: dict[str, list[str]] = {}
    body_at = None
    pos = 0
    for raw in head.split(b"\n"):
        line = raw.decode("ascii", "replace").strip()
        pos += len(raw) + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        fields[key.upper()] = vals
        if key.upper() == "DATA":
            body_at = pos
            break
    if body_at is None:
        raise ScanFileError(f"{path}: not a readable PCD file (no DATA line in the first 64 kB)")

    def ints(key: str) -> list[int]:
        try:
            return [int(v) for v in fields.get(key, [])]
        except ValueError:
            bad = " ".join(fields[key])
            raise ScanFileError(f"{path}: corrupted PCD header: {key} {bad} is not a list of integers") from None

    names, sizes = fields.get("FIELDS", []), ints("SIZE")
    counts = ints("COUNT") or [1] * len(names)
    points = (ints("POINTS") or [0])[0]
    problems = []
    if not names or len(sizes) != len(names) or len(counts) != len(names):
        problems.append(f"{len(names)} FIELDS but {len(sizes)} SIZE and {len(counts)} COUNT entries")
    if any(sz not in (1, 2, 4, 8) for sz in sizes):
        problems.append(f"SIZE {' '.join(map(str, sizes))} (each must be 1, 2, 4 or 8)")
    if any(not 1 <= c <= _PCD_MAX_RECORD for c in counts):
        problems.append(f"COUNT {' '.join(map(str, counts))} (each must be 1 to {_PCD_MAX_RECORD:,})")
    record = sum(sz * c for sz, c in zip(sizes, counts, strict=False)) if not problems else 0
    if record > _PCD_MAX_RECORD:
        problems.append(f"a {record:,} B point record (at most {_PCD_MAX_RECORD:,})")
    body = max(0, size - body_at)
    kind = (fields.get("DATA") or ["?"])[0].lower()
    if points < 0:
        problems.append(f"POINTS {points}")
    elif not problems:
        if kind == "binary" and points * record > body:
            problems.append(f"{points:,} points of {record} B need {points * record:,} B, the body has {body:,} B")
        elif kind == "binary_compressed":
            with path.open("rb") as f:
                f.seek(min(body_at, size))
                sizes_raw = f.read(8)
            if len(sizes_raw) < 8:
                problems.append("the compressed block's size fields")
            else:
                packed, unpacked = struct.unpack("<II", sizes_raw)
                if packed > body - 8 or unpacked != points * record or unpacked > max(packed, 1) * _LAZ_MAX_RATIO * 4:
                    problems.append(f"{points:,} points of {record} B do not match a {packed:,} B compressed block "
                                    f"of {unpacked:,} B")
        elif kind == "ascii" and points * sum(counts) * 2 > body + 1:
            problems.append(f"{points:,} ascii points cannot fit in a {body:,} B body")
    if problems:
        raise ScanFileError(f"{path}: corrupted PCD header: {'; '.join(problems)}")


def _pcd(path: Path) -> np.ndarray:
    from pypcd4 import PointCloud

    _check_pcd_header(path)
    try:
        pc = PointCloud.from_path(path)
    except Exception as e:  # noqa: BLE001 - pypcd4 raises many types for malformed headers and bodies
        raise ScanFileError(f"{path}: not a readable PCD file ({type(e).__name__}: {e})".splitlines()[0]) from None
    missing = [f for f in ("x", "y", "z") if f not in pc.fields]
    if missing:
        raise ScanFileError(f"{path}: PCD has no {', '.join(missing)} field (fields: {', '.join(pc.fields)})")
    cols = ["x", "y", "z"] + (["intensity"] if "intensity" in pc.fields else [])
    return np.asarray(pc.numpy(cols), dtype=np.float64)


_PLY_TYPE_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
                   "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply_header(path: Path) -> None:
    """Validate a PLY header's element counts against the file before plyfile reads the body.

    plyfile trusts the counts: ``element vertex -1`` in a binary file killed the whole interpreter
    with SIGFPE inside numpy (found by fuzzing), and a huge count allocates from the header. Counts
    must be non-negative integers whose smallest possible body (lists of length 0) fits in the file.
    """
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return  # not a PLY header we can check: plyfile reports it
    body = max(0, size - head.index(b"\n", end) - 1) if b"\n" in head[end:] else 0
    binary = False
    elements: list[tuple[str, int, int, int]] = []  # name, count, minimum bytes per element, properties
    problems = []
    for raw in head[:end].splitlines():
        words = raw.decode("ascii", "replace").split()
        if not words:
            continue
        if words[0] == "format" and len(words) > 1:
            binary = words[1].startswith("binary")
        elif words[0] == "element" and len(words) >= 3:
            try:
                count = int(words[2])
            except ValueError:
                problems.append(f"element {words[1]} has count {words[2]!r}")
                continue
            if not 0 <= count < 2**31:
                problems.append(f"element {words[1]} has count {count}")
                count = 0
            elements.append((words[1], count, 0, 0))
        elif words[0] == "property" and elements and len(words) >= 3:
            name, count, nbytes, nprops = elements[-1]
            kind = words[2] if words[1] == "list" else words[1]  # a list's minimum is its length field
            nbytes += _PLY_TYPE_SIZES.get(kind, 1)
            elements[-1] = (name, count, nbytes, nprops + 1)
    need = sum(c * (b if binary else 2 * max(p, 1)) for _, c, b, p in elements)
    if not problems and need > body + (0 if binary else 2):
        counts = ", ".join(f"{c:,} {n}" for n, c, _, _ in elements if c)
        problems.append(f"{counts} need at least {need:,} B of data, the file has {body:,} B")
    if problems:
        raise ScanFileError(f"{path}: corrupted PLY header: {'; '.join(problems)}")


def _ply(path: Path) -> np.ndarray:
    from plyfile import PlyData

    _check_ply_header(path)
    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"]
        names = vertex.data.dtype.names or ()
        missing = [f for f in ("x", "y", "z") if f not in names]
        if missing:
            raise ScanFileError(f"{path}: PLY vertices have no {', '.join(missing)} property")
        cols = [vertex[f] for f in ("x", "y", "z")] + ([vertex["intensity"]] if "intensity" in names else [])
    except ScanFileError:
        raise
    except Exception as e:  # noqa: BLE001 - plyfile raises many types for malformed files
        raise ScanFileError(f"{path}: not a readable PLY file ({type(e).__name__}: {e})".splitlines()[0]) from None
    return np.stack([np.asarray(c, dtype=np.float64) for c in cols], axis=1)


def _check_las_header(path: Path) -> None:
    """Validate the LAS public header's sizes against the file before laspy allocates anything from them.

    laspy trusts the header: a corrupted point count, VLR count or data offset makes it allocate
    gigabytes or spin. The fixed layout (LAS 1.0-1.4, little-endian) is read here and every count is
    bounded by what the file's size can hold.
    """
    import struct

    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(375)
    if len(head) < 227 or head[:4] != b"LASF":
        raise ScanFileError(f"{path}: not a LAS/LAZ file (no LASF signature or a header shorter than 227 B)")
    minor = head[25]
    header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
    point_format, record = struct.unpack_from("<BH", head, 104)
    (count,) = struct.unpack_from("<I", head, 107)
    if minor >= 4 and len(head) >= 255:
        (count64,) = struct.unpack_from("<Q", head, 247)
        count = max(count, count64)
    compressed = bool(point_format & 0xC0) or path.suffix.lower() == ".laz"
    problems = []
    if not 227 <= header_size <= min(size, offset if offset else size):
        problems.append(f"header size {header_size}")
    if offset > size:
        problems.append(f"point data offset {offset:,}")
    if n_vlrs * 54 > max(0, offset - header_size):
        problems.append(f"{n_vlrs:,} VLRs")
    if not 1 <= record <= 1024:
        problems.append(f"point record length {record}")
    if count * max(record, 1) > (size - min(offset, size)) * (_LAZ_MAX_RATIO if compressed else 1):
        problems.append(f"{count:,} points")
    if problems:
        raise ScanFileError(f"{path}: corrupted LAS header ({', '.join(problems)} do not fit in a {size:,} B file)")


def _las(path: Path) -> np.ndarray:
    import laspy

    _check_las_header(path)
    try:
        las = laspy.read(str(path))
    except Exception as e:  # noqa: BLE001 - laspy raises many types (and needs lazrs for .laz)
        raise ScanFileError(f"{path}: not a readable LAS/LAZ file ({type(e).__name__}: {e})".splitlines()[0]) from None
    cols = [np.asarray(las.x), np.asarray(las.y), np.asarray(las.z), np.asarray(las.intensity, dtype=np.float64)]
    return np.stack(cols, axis=1).astype(np.float64)


_LAZ_MAX_RATIO = 64
"""A LAZ file may decompress to at most this many times its size (real LiDAR compresses 5-10x)."""


_READERS = {".bin": read_kitti_bin, ".npy": _npy, ".npz": _npy, ".pcd": _pcd, ".ply": _ply, ".las": _las, ".laz": _las}


def read_cloud_file(path: str | Path) -> np.ndarray:
    """The points of one single-scan file (any suffix of `FILE_SUFFIXES` but ``.bag``), checked for shape and dtype."""
    p = Path(path)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        known = ", ".join(FILE_SUFFIXES)
        raise ScanFileError(f"{p}: unknown point-cloud format {p.suffix!r} (known: {known}, ROS 2 bag folders)")
    if not p.is_file():
        raise ScanFileError(f"{p}: no such file")
    if p.stat().st_size == 0:
        raise ScanFileError(f"{p}: empty file")
    pts = np.asarray(reader(p))
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ScanFileError(f"{p}: expected points of shape (N, 3+), got {pts.shape}")
    if pts.dtype.kind != "f":
        raise ScanFileError(f"{p}: expected float coordinates, got {pts.dtype}")
    return pts


def read_clouds(path: str | Path, *, topic: str | None = None, target_frame: str | None = None) -> Iterator[Cloud]:
    """Every scan in ``path``: one for a file, one per PointCloud2 message for a bag."""
    p = Path(path)
    if is_bag(p):
        for c in read_bag_clouds(p, topic, target_frame):
            yield Cloud(c.points, p, f"{p.stem}_{c.index:06d}", c.frame_id)
    else:
        yield Cloud(read_cloud_file(p), p, p.stem)


def expand_inputs(inputs: Sequence[str | Path]) -> list[Path]:
    """Files, folders (every known file inside, recursively, sorted; ROS 2 bag folders kept whole) and globs.

    Raises `ScanFileError` for a path that matches nothing. ``.label`` files and bag storage files
    inside a bag folder are not inputs.
    """
    out: list[Path] = []
    for item in inputs:
        s = str(item)
        matches = [Path(m) for m in sorted(glob.glob(s, recursive=True))] if glob.has_magic(s) else [Path(s)]
        if not matches:
            raise ScanFileError(f"{s}: no file matches this pattern")
        for p in matches:
            if p.is_dir() and not is_bag(p):
                bags = sorted(q.parent for q in p.rglob("metadata.yaml") if is_bag(q.parent))
                files = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in FILE_SUFFIXES
                               and not any(b in q.parents for b in bags))
                if not files and not bags:
                    raise ScanFileError(f"{p}: no point-cloud files in this folder")
                out.extend(sorted(files + bags))
            elif p.exists() or glob.has_magic(s):
                out.append(p)
            else:
                raise ScanFileError(f"{p}: no such file or folder")
    return out
