"""causalvad.model: the VAD planner in plain PyTorch.

  VAD(cfg)                      the model (stages: backbone, neck, bev_encoder, detection,
                                map_decoder, motion, planning, sites)
  model_preset(name)            "smoke" | "nano" | "tiny" -> ModelConfig
  vad_loss(outputs, targets, cfg.loss) -> {term: tensor, "total": tensor}
  decode(outputs, score_threshold) -> Predictions

Imports: data/ and the base floor. ``model.config`` loads no torch; the names above load the
modules that define them on first use, so reading a config (the CLI's presets) stays light.
"""

from causalvad.lazy import lazy_exports

_EXPORTS = {
    "VAD": "causalvad.model.vad", "VADOutputs": "causalvad.model.vad", "count_parameters": "causalvad.model.vad",
    "ModelConfig": "causalvad.model.config", "LossConfig": "causalvad.model.config", "model_preset": "causalvad.model.config",
    "vad_loss": "causalvad.model.losses", "Predictions": "causalvad.model.predictions", "decode": "causalvad.model.predictions",
}

__all__ = list(_EXPORTS)

__getattr__ = lazy_exports(__name__, _EXPORTS)
