"""The one exception root of lcdbench; the CLI turns any of these into a one-line error (exit 2)."""

from __future__ import annotations


class LcdError(Exception):
    """Root of every error lcdbench raises on purpose (bad input, bad config, unknown plugin)."""


class DataError(LcdError):
    """A data file is missing, truncated or inconsistent; the message names the file."""


class ConfigError(LcdError):
    """A protocol, option or configuration value is invalid."""


class PluginError(LcdError):
    """A plugin cannot be found or loaded."""


class WeightsError(LcdError):
    """Model weights are missing or do not fit the network."""


class NotImplementedYet(LcdError):
    """A command or feature that a later issue fills in."""
