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


class OutOfMemory(BackendError):
    """The device ran out of memory even at the smallest setting the backend can retry with.

    Attributes:
        retries: the engine.result.Retry records of the attempts before it gave up.
    """

    def __init__(self, message: str, retries: tuple = ()) -> None:
        super().__init__(message)
        self.retries = retries
