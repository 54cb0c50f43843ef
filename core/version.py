"""The installed version of prism-endo, recorded in every store, manifest and checkpoint."""

from importlib import metadata

try:
    __version__ = metadata.version("prism-endo")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
