"""Reading a YAML mapping with one-line errors that name the file (configs, label maps, splits)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def read_yaml_mapping(path: Path, error: type[Exception], what: str, expected: str) -> dict[str, Any]:
    """Parse ``path`` as a YAML mapping; raise ``error`` naming the file if it is missing, invalid or not a mapping.

    An empty file reads as an empty mapping. ``what`` names the file's role ("config file") and
    ``expected`` describes the mapping in the error message.
    """
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except yaml.YAMLError as e:
        raise error(f"{path}: not valid YAML ({e})".split("\n")[0]) from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise error(f"{path}: expected {expected}")
    return doc
