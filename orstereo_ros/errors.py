"""Error hierarchy: every error a user can cause derives from OrstereoError."""


class OrstereoError(Exception):
    """Root of all orstereo_ros errors."""


class InputError(OrstereoError, ValueError):
    """Bad input data: wrong encoding, size mismatch, NaN, unrectified calibration."""


class ConfigError(OrstereoError, ValueError):
    """Bad configuration or parameter value."""


class CheckpointError(OrstereoError):
    """Missing, corrupt or mismatched checkpoint file."""


class BagError(OrstereoError):
    """Unreadable, truncated or inconsistent bag."""


class BackendError(OrstereoError):
    """A backend that cannot be built here (e.g. PyTorch not importable)."""
