"""The installed distribution's version, in a module of its own so that any module can record it
(manifests) without importing the package's public namespace."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fewshotgait")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"
