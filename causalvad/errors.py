"""Errors shared by every config module; a leaf, so the configs import it without a circle."""


class ConfigError(ValueError):
    """A config value, override or config file that does not fit (the message names the field)."""
