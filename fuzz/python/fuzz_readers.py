"""Coverage-guided fuzzing (atheris) of the point-cloud readers: .bin, .pcd, .ply, .las/.laz, .npy and PointCloud2.

Every input must either parse into an (N, 3+) float array or raise `ScanFileError` (a ValueError
subclass naming the file); anything else — another exception type, a hang, a crash, a NaN-shaped
array of the wrong rank — is a finding. Seeds are generated here with the formats' own writers, not
copied from anywhere.

    python fuzz/python/fuzz_readers.py FORMAT [-max_total_time=SECONDS] [atheris/libFuzzer flags]
    FORMAT: bin pcd ply las npy pointcloud2

`make fuzz` runs every format for FUZZ_SECONDS (default 600).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import atheris
import numpy as np

with atheris.instrument_imports():
    # The third-party parsers too: their header handling is where the findings were, and without
    # instrumentation libFuzzer gets no coverage feedback from them (ours imports them lazily).
    import laspy  # noqa: F401
    import plyfile  # noqa: F401
    import pypcd4  # noqa: F401
    from tenext.data.formats import read_cloud_file
    from tenext.data.io import ScanFileError
    from tenext.data.pointcloud2 import decode_pointcloud2

FORMAT = sys.argv.pop(1) if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "bin"
SUFFIX = {"bin": ".bin", "pcd": ".pcd", "ply": ".ply", "las": ".las", "npy": ".npy", "pointcloud2": ""}[FORMAT]
WORK = Path(tempfile.mkdtemp(prefix=f"tenext-fuzz-{FORMAT}-"))
TARGET = WORK / f"input{SUFFIX}"


def _seed_corpus(folder: Path) -> None:
    """A few valid files written with the third-party writers (and our own .bin layout)."""
    folder.mkdir(parents=True, exist_ok=True)
    xyz = np.random.default_rng(0).uniform(-5, 5, (20, 3)).astype(np.float32)
    if FORMAT == "bin":
        np.hstack([xyz, np.zeros((20, 1), np.float32)]).tofile(folder / "seed.bin")
    elif FORMAT == "npy":
        np.save(folder / "seed.npy", xyz)
    elif FORMAT == "pcd":
        from pypcd4 import Encoding, PointCloud

        pc = PointCloud.from_xyz_points(xyz)
        for enc in (Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED):
            pc.save(folder / f"seed-{enc.value}.pcd", encoding=enc)
    elif FORMAT == "ply":
        from plyfile import PlyData, PlyElement

        v = np.empty(20, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        v["x"], v["y"], v["z"] = xyz.T
        for text in (True, False):
            PlyData([PlyElement.describe(v, "vertex")], text=text).write(str(folder / f"seed-{int(text)}.ply"))
    elif FORMAT == "las":
        import laspy

        las = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
        las.x, las.y, las.z = xyz.T.astype(np.float64)
        las.write(str(folder / "seed.las"))
    else:
        rec = np.zeros(20, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "<f4")])
        rec["x"], rec["y"], rec["z"] = xyz.T
        (folder / "seed.raw").write_bytes(b"\x00\x00\x00\x01\x00\x00\x00\x14" + rec.tobytes())


class _Field:
    def __init__(self, name: str, offset: int, datatype: int) -> None:
        self.name, self.offset, self.datatype = name, offset, datatype


class _Cloud:
    """A PointCloud2-shaped object whose header fields come from the fuzzer's bytes."""

    def __init__(self, data: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(data)
        self.height = fdp.ConsumeIntInRange(0, 8)
        self.width = fdp.ConsumeIntInRange(0, 64)
        self.point_step = fdp.ConsumeIntInRange(0, 64)
        self.row_step = fdp.ConsumeIntInRange(0, 4096)
        self.is_bigendian = fdp.ConsumeBool()
        names = ["x", "y", "z", "intensity", "ring"]
        self.fields = [_Field(names[k], fdp.ConsumeIntInRange(0, 64), fdp.ConsumeIntInRange(0, 9))
                       for k in range(fdp.ConsumeIntInRange(0, 5))]
        self.data = fdp.ConsumeBytes(fdp.remaining_bytes())


def test_one_input(data: bytes) -> None:
    """One fuzz case: parse or raise ScanFileError; nothing else is acceptable."""
    try:
        if FORMAT == "pointcloud2":
            out = decode_pointcloud2(_Cloud(data), "fuzz")
        else:
            TARGET.write_bytes(data)
            out = read_cloud_file(TARGET)
    except ScanFileError:
        return
    assert out.ndim == 2 and out.shape[1] >= 3 and out.dtype.kind == "f", (out.shape, out.dtype)


def main() -> None:
    """Seed the corpus folder (the first positional argument, or WORK/corpus) and run atheris."""
    corpus = [a for a in sys.argv[1:] if not a.startswith("-")]
    if not corpus:
        folder = WORK / "corpus"
        _seed_corpus(folder)
        sys.argv.append(str(folder))
    else:
        _seed_corpus(Path(corpus[0]))
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
