"""The installed version, in a leaf module (the package's ``__init__`` is the Python API)."""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("traction")
except _metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"
