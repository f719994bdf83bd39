"""Training configuration: frozen dataclasses loaded strictly from YAML, with ``--set key=value`` overrides.

An unknown key anywhere is an error naming the key and the file; values are type-checked against the
dataclass fields; the resolved config is saved (as YAML text) with every checkpoint.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tenext._yaml import read_yaml_mapping

__all__ = ["ConfigError", "DataConfig", "ModelConfig", "OptimConfig", "TrainConfig", "apply_overrides", "config_to_yaml",
           "load_config", "scene_params"]


class ConfigError(ValueError):
    """A configuration file or override is invalid (the message names the key and the file)."""


@dataclass(frozen=True)
class DataConfig:
    """Where the scans come from and how they become network input."""

    train: tuple[str, ...] = ()
    """Files, folders or split YAMLs of training scans."""
    val: tuple[str, ...] = ()
    """Files, folders or split YAMLs of validation scans."""
    synthetic_train: int = 0
    """Number of simulated training scans (seeds ``synthetic_seed ...``), generated once into ``synthetic_dir``."""
    synthetic_val: int = 0
    """Number of simulated validation scans (seeds after the training ones)."""
    synthetic_seed: int = 0
    synthetic_dir: str = ""
    """Cache of simulated scans (default: ``<out_dir>/synthetic``)."""
    synthetic_columns: int = 1024
    synthetic_scene: dict[str, Any] = field(default_factory=dict)
    """`tenext.data.synthetic.SceneParams` overrides for the simulated scans (empty: the defaults).

    ``{clear_radius: 0.6, terrain_clear: [3, 1, 1]}`` puts hazards right beside the sensor, as in the
    scans a robot takes while it drives among them (``configs/sim_nav.yaml``)."""
    label_map: str = ""
    """A shipped label map name or a YAML path; empty = per dataset (semantickitti / rellis / synthetic)."""
    voxel_size: float = 0.2
    crop_min: float = 0.0
    """Drop points closer than this (metres, horizontal); 0 = off."""
    crop_max: float = 0.0
    """Drop points farther than this (metres, horizontal); 0 = off."""
    augment_yaw: bool = False
    augment_flip: bool = False
    augment_scale: float = 0.0
    augment_jitter: float = 0.0


@dataclass(frozen=True)
class ModelConfig:
    """Which registered model, with which overrides of its defaults."""

    name: str = "tenext"
    overrides: dict[str, Any] = field(default_factory=dict)
    init: str = ""
    """A checkpoint whose model weights start this run (fine-tuning); optimizer and schedule start fresh."""


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with cosine warm restarts stepped every iteration (DESIGN.md section 6, released values)."""

    lr: float = 5e-4
    weight_decay: float = 0.05
    batch_size: int = 8
    epochs: int = 100
    t0_epochs: float = 90.0
    warmup_epochs: float = 0.0
    patience: int = 15
    grad_clip: float = 0.0


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run."""

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    out_dir: str = "runs/tenext"
    seed: int = 0
    threads: int = 0
    """Torch and core threads per process (0 = torch's default)."""
    checkpoint_every: int = 0
    """Also checkpoint every N iterations inside an epoch (0 = only at epoch ends)."""
    max_iters_per_epoch: int = 0
    """Cap iterations per epoch (0 = all scans), for quick runs."""


def _check_type(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return _from_dict(tp, value, where)
    if origin is tuple:
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        (inner, _) = typing.get_args(tp)
        return tuple(_check_type(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return dict(value)
    if origin in (typing.Union, types.UnionType):
        return value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):  # YAML 1.1 reads "1e-4" (no dot) as a string
        try:
            return float(value)
        except ValueError:
            pass
    if tp in (int, float, str, bool) and not (isinstance(value, tp) and not (tp is int and isinstance(value, bool))):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
    return value


def _from_dict(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(names))})")
    kwargs = {k: _check_type(v, hints[k], f"{where}.{k}" if where else k) for k, v in data.items()}
    return cls(**kwargs)


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    return obj


def config_to_yaml(cfg: TrainConfig) -> str:
    """The resolved config as YAML text (what checkpoints store)."""
    return yaml.safe_dump(_to_plain(cfg), sort_keys=False)


def apply_overrides(data: dict[str, Any], overrides: list[str], source: str = "--set") -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (values parsed as YAML) to a plain config mapping."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source} {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ConfigError(f"{source} {item!r}: value is not valid YAML ({e})") from None
        node = data
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{source} {item!r}: {p} is not a section")
        node[parts[-1]] = value
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """Load a `TrainConfig` from YAML (or defaults), apply overrides, and validate strictly."""
    data: dict[str, Any] = {}
    where = "config"
    if path is not None:
        p = Path(path)
        where = str(p)
        data = read_yaml_mapping(p, ConfigError, "config file", "a mapping at the top level")
    data = apply_overrides(data, overrides or [])
    cfg = _from_dict(TrainConfig, data, where)
    _validate(cfg, where)
    return cfg


def _validate(cfg: TrainConfig, where: str) -> None:
    o, d = cfg.optim, cfg.data
    checks = [
        (o.lr > 0, "optim.lr must be > 0"),
        (o.weight_decay >= 0, "optim.weight_decay must be >= 0"),
        (o.batch_size >= 1, "optim.batch_size must be >= 1"),
        (o.epochs >= 1, "optim.epochs must be >= 1"),
        (o.t0_epochs > 0, "optim.t0_epochs must be > 0"),
        (o.warmup_epochs >= 0, "optim.warmup_epochs must be >= 0"),
        (o.patience >= 1, "optim.patience must be >= 1"),
        (d.voxel_size > 0, "data.voxel_size must be > 0"),
        (d.synthetic_train >= 0 and d.synthetic_val >= 0, "data.synthetic_* counts must be >= 0"),
        (bool(d.train) or d.synthetic_train > 0, "no training data: set data.train or data.synthetic_train"),
        (cfg.threads >= 0 and cfg.checkpoint_every >= 0 and cfg.max_iters_per_epoch >= 0, "counts must be >= 0"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ConfigError(f"{where}: {msg}")
    _validate_scene(d.synthetic_scene, where)


def _validate_scene(scene: dict[str, Any], where: str) -> None:
    """``data.synthetic_scene`` names only `SceneParams` fields, with values it accepts."""
    from dataclasses import fields

    from tenext.data.synthetic import SceneParams

    known = {f.name for f in fields(SceneParams)}
    unknown = sorted(set(scene) - known)
    if unknown:
        raise ConfigError(f"{where}: data.synthetic_scene: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    try:
        scene_params(scene)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: data.synthetic_scene: {e}") from None


def scene_params(scene: dict[str, Any]) -> Any:
    """The `SceneParams` of a ``data.synthetic_scene`` mapping (lists become tuples; numbers are checked)."""
    from tenext.data.synthetic import SceneParams

    values = {}
    for key, value in scene.items():
        if isinstance(value, list):
            value = tuple(float(v) for v in value)
            if len(value) != len(getattr(SceneParams, key)):
                raise ValueError(f"{key} needs {len(getattr(SceneParams, key))} values, got {len(value)}")
            if any(not v >= 0 for v in value):
                raise ValueError(f"{key} must be >= 0")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ValueError(f"{key} must be a number >= 0, got {value!r}")
        values[key] = value
    return SceneParams(**values)
