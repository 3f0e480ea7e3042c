"""The one error type a user sees: a single line that names the problem and the fix."""

from __future__ import annotations


class EdgeflowError(Exception):
    """An error caused by the user's input or environment; printed as one line, exit code 2."""


class ConfigError(EdgeflowError):
    """A bad key, value or group choice in the configuration."""


class DataError(EdgeflowError):
    """A dataset, recording or artifact that fails validation."""


class MissingDependencyError(EdgeflowError):
    """An optional package is missing; the message names the extra to install."""
