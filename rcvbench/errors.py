"""The exception types users see.

Every error a user can cause (a bad path, a malformed file, an unknown name, an impossible
configuration, a bad numeric input) raises one of these, with a message that names the
file or field and says what was expected. The CLI prints ``str(error)`` on one line and
exits with status 2. Bugs are not wrapped: they stay tracebacks.
"""

from __future__ import annotations


class RcvbenchError(Exception):
    """Base class of every error rcvbench reports to users."""


class ConfigError(RcvbenchError):
    """A configuration file, key, value or preset is wrong."""


class DatasetError(RcvbenchError):
    """A dataset on disk is missing, malformed or inconsistent."""


class InputError(RcvbenchError, ValueError):
    """A numeric input to a public function is out of its domain (shape, NaN, sign)."""


class CheckpointError(RcvbenchError):
    """A checkpoint is missing, corrupt, or belongs to another configuration."""


class RecordingError(RcvbenchError):
    """A Rerun recording cannot be written, read or shown."""


class AblationError(RcvbenchError):
    """An ablation matrix is malformed or its run store is inconsistent."""
