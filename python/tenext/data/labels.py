"""Binary traversability label maps: raw dataset class ids -> 1 (traversable), 0 (not), -1 (ignored).

The tables ship as YAML files in ``tenext/data/labels/`` (``semantickitti``, ``rellis``, ``binary``,
``synthetic``); a user passes one of those names or the path of their own YAML with the same keys
(``traversable``, ``ignore``: lists of raw ids; every other id is non-traversable).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tenext._yaml import read_yaml_mapping

__all__ = ["IGNORE", "LabelMap", "available_label_maps", "load_label_map"]

IGNORE = -1
"""Binary label of points that take no part in loss or metrics."""
_DIR = Path(__file__).with_name("labels")


@dataclass(frozen=True)
class LabelMap:
    """A binary traversability table over raw class ids (0..65535)."""

    name: str
    traversable: frozenset[int]
    ignore: frozenset[int]

    def lut(self) -> np.ndarray:
        """int8 lookup table of length 65536: raw id -> 1 / 0 / -1."""
        table = np.zeros(1 << 16, dtype=np.int8)
        table[list(self.traversable)] = 1
        table[list(self.ignore)] = IGNORE
        return table

    def binarize(self, raw: np.ndarray) -> np.ndarray:
        """Map raw labels (uint32 ``.label`` entries or class ids) to int8 1 / 0 / -1 (low 16 bits used)."""
        return self.lut()[np.asarray(raw).astype(np.uint32) & 0xFFFF]


def available_label_maps() -> list[str]:
    """Names of the label maps shipped with the package."""
    return sorted(p.stem for p in _DIR.glob("*.yaml"))


def load_label_map(name_or_path: str | Path) -> LabelMap:
    """Load a shipped label map by name, or a user's YAML file by path.

    Raises ``ValueError`` naming the file for unknown keys, ids outside 0..65535 or ids that are
    both traversable and ignored.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = _DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise ValueError(f"unknown label map {name_or_path!r}; shipped: {', '.join(available_label_maps())}")
    doc = read_yaml_mapping(path, ValueError, "label map file", "a mapping with 'traversable' and 'ignore' lists")
    unknown = set(doc) - {"name", "traversable", "ignore", "default"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    sets = {}
    for key in ("traversable", "ignore"):
        ids = doc.get(key) or []
        if not isinstance(ids, list) or not all(isinstance(i, int) and 0 <= i < (1 << 16) for i in ids):
            raise ValueError(f"{path}: '{key}' must be a list of class ids in 0..65535")
        sets[key] = frozenset(ids)
    both = sets["traversable"] & sets["ignore"]
    if both:
        raise ValueError(f"{path}: ids {sorted(both)} are both traversable and ignored")
    return LabelMap(str(doc.get("name", path.stem)), sets["traversable"], sets["ignore"])
