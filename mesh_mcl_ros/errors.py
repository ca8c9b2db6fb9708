"""Exception classes. Every message says what went wrong and what to do about it."""


class MeshMclError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(MeshMclError, ValueError):
    """A configuration value or file is invalid."""


class MeshLoadError(MeshMclError):
    """A mesh file cannot be read or is not usable as a map (empty, millimetres, no floor)."""


class NoFloorError(MeshLoadError):
    """Floor extraction found no standable surface."""


class InputError(MeshMclError, ValueError):
    """A point cloud or pose given to the core is empty, non-finite or has the wrong shape."""


class ModelFileError(MeshMclError):
    """An exported model or checkpoint is corrupt, foreign or made for another mesh."""


class BagError(MeshMclError):
    """A bag file cannot be read or written."""
