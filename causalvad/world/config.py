"""Configuration of the Causal Driving World: counts, sensors, seed and the confounder knobs.

Every knob is a plain dataclass field, so the command line sets it as ``key=value`` through
``causalvad.config.apply_overrides`` (an unknown key is an error listing the valid ones).

The five confounder knobs run from 0 (off: the correlation is absent from train) to 1
(paper-like strength). They shape only *which scenes are drawn* in ``train``/``val``; the
expert's causal mechanism (what makes it brake, turn or slow down) never depends on them.
See ``causalvad.world.latents`` for exactly what each knob does.

``decorrelated=true`` turns the world into the *oracle world* (``causalvad.world.oracle``):
train/val keep every cause's exposure under the knobs but let no map correlate travel with a
cause (``oracle_mode``: "exposure", the default, or "marginals", the first oracle, which keeps
the latent marginals and loses exposure); the counterfactual suites are unchanged. It is not a knob (not in ``KNOBS``, not in the
samples' context knobs); a decorrelated store's frames carry ``scene_decorrelated: true``.
"""

from __future__ import annotations

from dataclasses import dataclass

from causalvad.config import ConfigError

TRAIN_SPLITS = ("train", "val")
COUNTERFACTUAL_SPLITS = ("cf_empty_intersection", "cf_midblock_brake", "cf_jaywalk", "cf_cones_alone", "cf_cut_in")
SPLITS = TRAIN_SPLITS + COUNTERFACTUAL_SPLITS
SENSORS = ("raster", "camera")
ORACLE_MODES = ("exposure", "marginals")
COMMAND_SOURCES = ("future", "route")  # causalvad.world.command
KNOBS = ("ego_inertia", "straight_bias", "intersection_decel", "co_occurrence", "map_inertia")


@dataclass
class WorldConfig:
    """All knobs of the world generator (units: metres, seconds, m/s).

    Counts: ``num_train``, ``num_val`` samples; ``num_cf`` samples per counterfactual suite.
    A split is generated scene by scene (``min_frames``..``max_frames`` key frames 0.5 s apart
    each) and sharded ``samples_per_shard`` samples per shard; the last scene of a shard is cut
    short so that the counts are exact.
    """

    seed: int = 0
    num_train: int = 8000
    num_val: int = 1000
    num_cf: int = 500
    samples_per_shard: int = 250
    min_frames: int = 10
    max_frames: int = 20

    # Sensors: any of "raster", "camera".
    sensors: tuple = ("raster",)
    raster_height: int = 100  # rows along y (0.6 m each over y in [-30, 30])
    raster_width: int = 100  # columns along x (0.3 m each over x in [-15, 15])
    image_height: int = 64
    image_width: int = 176
    raster_noise: float = 0.03  # std of the height/intensity noise on returns (m / unit)
    raster_dropout: float = 0.02  # share of cells whose return is lost in clear weather
    weather_max: float = 1.0  # weather level is drawn uniformly in [0, weather_max] per scene

    # Confounder knobs (0 off .. 1 paper-like); see causalvad.world.latents.
    ego_inertia: float = 1.0
    straight_bias: float = 1.0
    intersection_decel: float = 1.0
    co_occurrence: float = 1.0
    map_inertia: float = 1.0
    # The oracle world (the audit's positive control): train/val causes drawn apart from their
    # map correlates, by oracle_mode; see causalvad.world.oracle.
    decorrelated: bool = False
    # Which oracle ``decorrelated=true`` draws: "exposure" (default) keeps each cause's exposure
    # (frames where it acts on the expert) and lets no map correlate travel with it
    # (causalvad.world.oracle_exposure); "marginals" is the first oracle, a product of the
    # latent families' marginals, which loses exposure (causalvad.world.oracle).
    oracle_mode: str = "exposure"

    # Navigation command (causalvad.world.command): "future" is VAD's +-2 m rule on the sample's
    # own expert future (default); "route" the same rule on the route point the ego reaches at
    # its current speed in route_command_horizon_s seconds, so it never reads the response.
    command_source: str = "future"
    route_command_horizon_s: float = 3.0

    # Expert and simulation.
    sim_hz: int = 10  # kinematic-bicycle / agent integration rate; samples are taken at 2 Hz
    decel_threshold: float = 1.0  # m/s: a frame is "decelerating" when the expert's speed drops by more than this over its 3 s future
    collision_margin: float = 0.2  # m added around the ego box in the no-collision check
    max_scene_attempts: int = 6  # redraws of a scene whose expert cannot stay collision-free

    # Onset scenes (causalvad.world.onset): this share of train/val scenes holds a cause that
    # starts onset_lead_s before a key frame while the ego's past is the event-free version's;
    # kept when the expert's response to it is >= onset_response_floor (m), else redrawn up to
    # onset_attempts times (then the scene is an ordinary one). 0.25, measured on 2,000 nano
    # train frames (docs/world.md#onset-scenes): onset key frames 0 -> 33 (66 at 0.5) while the
    # world's braking and junction rates move by about a quarter (half at 0.5); 0 is the world
    # before onset scenes.
    onset_share: float = 0.25
    onset_lead_s: float = 1.0
    onset_response_floor: float = 0.5
    onset_attempts: int = 12

    def validate(self) -> "WorldConfig":
        """Raise ConfigError naming the field when a value is out of its range."""
        for name in KNOBS + ("weather_max", "raster_dropout", "onset_share"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
                raise ConfigError(f"world config field {name!r} is {value!r}; expected a number in [0, 1]")
        if not isinstance(self.decorrelated, bool):
            raise ConfigError(f"world config field 'decorrelated' is {self.decorrelated!r}; expected true or false")
        if self.oracle_mode not in ORACLE_MODES:
            raise ConfigError(f"world config field 'oracle_mode' is {self.oracle_mode!r}; expected one of {', '.join(ORACLE_MODES)}")
        if self.command_source not in COMMAND_SOURCES:
            raise ConfigError(f"world config field 'command_source' is {self.command_source!r}; expected one of {', '.join(COMMAND_SOURCES)}")
        if not isinstance(self.route_command_horizon_s, (int, float)) or not self.route_command_horizon_s > 0:
            raise ConfigError(f"world config field 'route_command_horizon_s' is {self.route_command_horizon_s!r}; expected seconds > 0")
        for name in ("num_train", "num_val", "num_cf"):
            if getattr(self, name) < 0:
                raise ConfigError(f"world config field {name!r} is {getattr(self, name)}; expected a count >= 0")
        for name in ("samples_per_shard", "raster_height", "raster_width", "image_height", "image_width", "sim_hz", "max_scene_attempts", "onset_attempts"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"world config field {name!r} is {getattr(self, name)}; expected a positive integer")
        if self.sim_hz % 2:
            raise ConfigError(f"world config field 'sim_hz' is {self.sim_hz}; expected an even rate (samples are taken at 2 Hz)")
        if not 1 <= self.min_frames <= self.max_frames:
            raise ConfigError(f"world config fields 'min_frames'/'max_frames' are {self.min_frames}/{self.max_frames}; expected 1 <= min_frames <= max_frames")
        bad = [s for s in self.sensors if s not in SENSORS]
        if bad or not self.sensors:
            raise ConfigError(f"world config field 'sensors' is {list(self.sensors)}; expected a non-empty list of {', '.join(SENSORS)}")
        if not 0.0 <= self.onset_lead_s <= 2.0:
            raise ConfigError(f"world config field 'onset_lead_s' is {self.onset_lead_s}; expected seconds in [0, 2] (the history simulated before a key frame)")
        if self.onset_response_floor < 0:
            raise ConfigError(f"world config field 'onset_response_floor' is {self.onset_response_floor}; expected metres >= 0")
        if self.raster_noise < 0:
            raise ConfigError(f"world config field 'raster_noise' is {self.raster_noise}; expected >= 0")
        return self

    def count(self, split: str) -> int:
        """Number of samples requested for ``split``."""
        check_split(split)
        return {"train": self.num_train, "val": self.num_val}.get(split, self.num_cf)

    def knobs(self) -> dict:
        return {name: float(getattr(self, name)) for name in KNOBS}


# Fields added since stores were first written, with the value a store without them was made
# with: a manifest records one only when it differs (so older stores still resume and verify),
# and reading a manifest fills in the missing ones (``causalvad.world.pairs_store``).
LATER_FIELDS = {"oracle_mode": "exposure", "command_source": "future", "route_command_horizon_s": 3.0,
                "onset_share": 0.0, "onset_lead_s": 1.0, "onset_response_floor": 0.5, "onset_attempts": 12}


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    return split


PRESETS = {
    # Seconds, for tests: ~40 train, 10 val, 10 per counterfactual suite, both sensors.
    "smoke": dict(num_train=40, num_val=10, num_cf=10, samples_per_shard=20, sensors=("raster", "camera")),
    # The embedded default: trains a planner on this CPU in minutes; raster only.
    "nano": dict(num_train=8000, num_val=1000, num_cf=500, samples_per_shard=250, sensors=("raster",)),
    # nuScenes-sized (28,130 train / 6,019 val key frames), both sensors.
    "full": dict(num_train=28130, num_val=6019, num_cf=1000, samples_per_shard=250, sensors=("raster", "camera")),
}


def world_preset(name: str) -> WorldConfig:
    """The named preset (smoke, nano, full) as a validated WorldConfig."""
    if name not in PRESETS:
        raise ConfigError(f"unknown world preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return WorldConfig(**PRESETS[name]).validate()
