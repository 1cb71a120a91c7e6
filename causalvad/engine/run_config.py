"""The run config: what `causalvad train` resolves from a preset and overrides, and saves as
``config.yaml`` beside every run (``model.*``, ``train.*``, ``scis.*`` keys)."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

from causalvad.config import apply_overrides, from_dict, read_yaml
from causalvad.engine.config import TrainConfig, train_preset
from causalvad.errors import ConfigError
from causalvad.model.config import ModelConfig, model_preset
from causalvad.scis.config import SCISConfig

PRESETS = ("smoke", "nano", "tiny", "sparse-smoke", "sparse-nano", "sparse-tiny", "privileged-smoke", "privileged-nano")


@dataclasses.dataclass
class RunConfig:
    """Everything a training run needs: ``model.*``, ``train.*``, ``scis.*`` keys."""

    preset: str = "nano"
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    scis: SCISConfig = dataclasses.field(default_factory=SCISConfig)


def run_preset(name: str, overrides: typing.Iterable[str] = ()) -> RunConfig:
    """The preset ``name`` (smoke | nano | tiny, or sparse-smoke | sparse-nano | sparse-tiny: SparseDrive
    at those sizes, model.arch=sparsedrive; privileged-smoke | privileged-nano: the GT-token planner,
    model.arch=privileged) with ``key=value`` overrides applied."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    cfg = apply_overrides(RunConfig(preset=name, model=model_preset(name), train=train_preset(name), scis=SCISConfig()),
                          overrides)
    cfg.model.validate()  # a bad model.* value is named here, before any data is read
    return cfg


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
    data = read_yaml(path)
    try:
        return saved_run_config(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
