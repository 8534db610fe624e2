"""Typed errors of the network package: each says what was wrong and what to do."""


class NetworkError(ValueError):
    """Base class of the network package's user-facing errors."""


class NetworkConfigError(NetworkError):
    """A `UHMRConfig` that cannot be built (unknown kind, inconsistent sizes)."""


class InputShapeError(NetworkError):
    """Images or view mask of the wrong shape, dtype or resolution."""


class ViewCountError(NetworkError):
    """A sample with a view count the network cannot take (no views, or not the fixed count)."""


class MeanParamsError(NetworkError):
    """A mean-parameters file that is missing keys or has the wrong shapes."""


class CheckpointError(NetworkError):
    """A checkpoint file that cannot be read, or whose tensors do not fit the model."""
