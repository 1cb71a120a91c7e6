"""The errors a command reports to the user as ``causalvad CMD: error: ...`` (exit 1).

A leaf of the base floor: the configs and the CLI import it without loading torch or a circle.
"""


class ConfigError(ValueError):
    """A config value, override or config file that does not fit (the message names the field)."""


class NonFiniteLossError(RuntimeError):
    """Training met NaN or inf (a loss term, a model output, the gradient norm or the weights);
    the message names the step and the term, and no bad checkpoint was written."""


class PeerLostError(RuntimeError):
    """Under torchrun, a collective failed: another rank died or hung (or this one broke)."""
