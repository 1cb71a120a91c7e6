"""Configs are plain dataclasses; this module gives them presets, key=value overrides and YAML.

Each stage owns its dataclass (``world.config.WorldConfig``, ``model.config.ModelConfig``,
``engine.config.TrainConfig``, ``scis.config.SCISConfig``); ``RunConfig`` bundles those a
training run needs, and is what is saved as ``config.yaml`` beside every run.

Overrides are ``dotted.key=value`` strings; the value is parsed as YAML 1.2 (``3``, ``0.5``,
``1e-4``, ``true``, ``[5, 2, 3]``, ``kmeans``; numbers read as Python reads them, so ``1e-4`` is a
float and ``010`` is ten) and must fit the field's current type. An unknown key is an error that
lists the valid ones. Config files are read with the same YAML 1.2 rules.
"""

from __future__ import annotations

import dataclasses
import os
import re
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from causalvad.atomic import atomic_write_text
from causalvad.errors import ConfigError  # noqa: F401  (re-exported: most modules import it from here)

T = TypeVar("T")


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with the YAML 1.2 core schema for plain scalars: ``1e-4`` is a
    float, ``010`` is 10, ``0o10`` is 8, only true/false are booleans (``yes``, ``on`` stay strings)."""


_CORE_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("bool", "int", "float", "null")}
_Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in _CORE_TAGS]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
for _tag, _pattern, _first in (
    ("null", r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
    ("bool", r"^(?:true|True|TRUE|false|False|FALSE)$", list("tTfF")),
    ("int", r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$", list("-+0123456789")),
    ("float", r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$",
     list("-+.0123456789")),
):
    _Yaml12Loader.add_implicit_resolver(f"tag:yaml.org,2002:{_tag}", re.compile(_pattern), _first)


def _construct_int(loader, node):
    text = loader.construct_scalar(node)
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text, 10)


def _construct_float(loader, node):
    text = loader.construct_scalar(node).lower()
    if text.endswith(".inf"):
        return float("-inf") if text.startswith("-") else float("inf")
    if text == ".nan":
        return float("nan")
    return float(text)


_Yaml12Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_Yaml12Loader.add_constructor("tag:yaml.org,2002:float", _construct_float)


def load_yaml(text: str):
    """Parse YAML text with the 1.2 core schema (see ``_Yaml12Loader``)."""
    return yaml.load(text, Loader=_Yaml12Loader)  # noqa: S506 - a SafeLoader subclass: no code runs


def to_dict(cfg) -> dict:
    """Dataclass (nested) -> plain dict of YAML-safe values (tuples become lists)."""

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(cfg)


def _coerce(value: Any, current: Any, key: str):
    """Fit a parsed value to the type of the field's current value."""
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key!r} is a section; give its fields as {key}.<field>=value")
        return from_dict(type(current), value, base=current, where=key)
    if current is None or value is None:
        return value
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key {key!r} expects true or false, got {value!r}")
    if isinstance(current, int) and not isinstance(current, bool):
        value = _python_number(value)
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"config key {key!r} expects an integer, got {value!r}")
    if isinstance(current, float):
        value = _python_number(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"config key {key!r} expects a number, got {value!r}")
    if isinstance(current, str):
        if isinstance(value, (dict, list)):
            raise ConfigError(f"config key {key!r} expects text, got {value!r}")
        return str(value)
    if isinstance(current, (tuple, list)):
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
            if current and not isinstance(current[0], str):
                value = [_parse_value(v) for v in value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key!r} expects a list, got {value!r}")
        if current:
            value = [_coerce(v, current[0], key) for v in value]
        return type(current)(value)
    return value


def _python_number(value):
    """A string Python reads as a number (``1e-4``, ``1_000``, ``inf``) becomes that number."""
    if isinstance(value, str):
        text = value.strip()
        for parse in (int, float):
            try:
                return parse(text)
            except ValueError:
                pass
    return value


def _parse_value(raw: str):
    """An override's value: YAML 1.2; text that is not valid YAML stays a string."""
    if raw.strip() == "":
        return ""
    try:
        return load_yaml(raw)
    except yaml.YAMLError:
        return raw


def from_dict(cls: type[T], data: dict, base: T | None = None, where: str = "") -> T:
    """Build ``cls`` from a dict, starting from ``base`` (or the defaults); unknown keys are errors."""
    cfg = base if base is not None else cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    names = set(fields)
    changes = {}
    for key, value in (data or {}).items():
        full = f"{where}.{key}" if where else key
        if key not in names:
            raise ConfigError(f"unknown config key {full!r}; valid keys here: {', '.join(sorted(names))}")
        if value is None and getattr(cfg, key) is not None and not _optional(fields[key]):
            raise ConfigError(f"config key {full!r} expects a value like {getattr(cfg, key)!r}, got null "
                              "(YAML reads ~, null and a bare # as null)")
        changes[key] = _coerce(value, getattr(cfg, key), full)
    return dataclasses.replace(cfg, **changes)


def _optional(field: dataclasses.Field) -> bool:
    """The field may hold None: its annotation says so (``X | None``, ``Optional[X]``, ``Any``)."""
    annotation = str(field.type)
    return "None" in annotation or "Optional" in annotation or annotation in ("Any", "typing.Any")


def apply_overrides(cfg: T, overrides: typing.Iterable[str]) -> T:
    """Apply ``a.b=value`` strings to a (nested) dataclass, returning a new one."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(part == "" for part in key.split(".")):
            raise ConfigError(f"override {item!r} has an empty key; expected dotted.key=value, e.g. train.lr=1e-4")
        value = _parse_value(raw)
        nested: dict = {}
        node = nested
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
        cfg = from_dict(type(cfg), nested, base=cfg)
    return cfg


def valid_keys(cfg, prefix: str = "") -> list[str]:
    out = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out += valid_keys(value, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}")
    return out


def save_yaml(cfg, path: str | os.PathLike) -> None:
    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))


def _read_yaml(path: Path) -> dict:
    try:
        data = load_yaml(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"config file {path} is not valid YAML: {e}") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"config file {path} holds a {type(data).__name__}, expected a mapping of config keys")
    return data or {}


# ---- the run: what `causalvad train` resolves and saves as config.yaml ---------------------

PRESETS = ("smoke", "nano", "tiny", "sparse-smoke", "sparse-nano", "sparse-tiny", "privileged-smoke", "privileged-nano")


def _model_default():
    from causalvad.model.config import ModelConfig

    return ModelConfig()


def _train_default():
    from causalvad.engine.config import TrainConfig

    return TrainConfig()


def _scis_default():
    from causalvad.scis.config import SCISConfig

    return SCISConfig()


@dataclasses.dataclass
class RunConfig:
    """Everything a training run needs: ``model.*``, ``train.*``, ``scis.*`` keys."""

    preset: str = "nano"
    model: Any = dataclasses.field(default_factory=_model_default)
    train: Any = dataclasses.field(default_factory=_train_default)
    scis: Any = dataclasses.field(default_factory=_scis_default)


def run_preset(name: str, overrides: typing.Iterable[str] = ()) -> RunConfig:
    """The preset ``name`` (smoke | nano | tiny, or sparse-smoke | sparse-nano | sparse-tiny: SparseDrive
    at those sizes, model.arch=sparsedrive; privileged-smoke | privileged-nano: the GT-token planner,
    model.arch=privileged) with ``key=value`` overrides applied."""
    from causalvad.engine.config import train_preset
    from causalvad.model.config import model_preset
    from causalvad.scis.config import SCISConfig

    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    cfg = RunConfig(preset=name, model=model_preset(name), train=train_preset(name), scis=SCISConfig())
    return apply_overrides(cfg, overrides)


# Fields whose default changed after runs were saved without them: such a run was trained with
# the value here, so it loads with it, not with today's default.
PREDATED_DEFAULTS = {("model", "planning_map_keys"): "polyline"}


def saved_run_config(data: dict) -> RunConfig:
    """A saved run config (config.yaml, a checkpoint's 'config'): the preset's defaults, then
    ``PREDATED_DEFAULTS`` for the fields it predates, then every saved value over them."""
    base = run_preset(data.get("preset", "nano"))
    for (section, name), value in PREDATED_DEFAULTS.items():
        if name not in (data.get(section) or {}):
            base = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section), **{name: value})})
    return from_dict(RunConfig, data, base=base)


def load_run_config(path) -> RunConfig:
    """Read a run's config.yaml (``saved_run_config``)."""
    path = Path(path)
    data = _read_yaml(path)
    try:
        return saved_run_config(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
