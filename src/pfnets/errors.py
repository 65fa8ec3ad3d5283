"""The error types of pfnets: every one names the value and what was expected.

Library code raises these (never a bare assert, never a message naming a
command-line flag); :mod:`pfnets.cli` adds the flag when it reports one. All
derive from :class:`PfnetsError`, itself a ``ValueError``, so callers that
catch ``ValueError`` keep working.
"""

from __future__ import annotations

__all__ = [
    "PfnetsError",
    "ConfigError",
    "DatasetError",
    "ModelFileError",
    "MapFileError",
    "LogFileError",
]


class PfnetsError(ValueError):
    """Base of pfnets' errors: a bad value, file or setting, named in the message."""


class ConfigError(PfnetsError):
    """A bad config key or value; the message names the key and what was expected."""


class DatasetError(PfnetsError):
    """A dataset file that is missing, truncated, foreign or inconsistent; names the file."""


class ModelFileError(PfnetsError):
    """A model file that is missing, foreign, of an unknown kind or version; names the file."""


class MapFileError(PfnetsError):
    """A map file (ROS map_server YAML or its image) that is missing or malformed; names
    the file (and the YAML field or the line)."""


class LogFileError(PfnetsError):
    """A robot log (CARMEN) that is missing or malformed; names the file and the line."""
