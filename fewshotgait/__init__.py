"""fewshotgait: benchmark few-shot adaptation methods for soft-sensor gait estimation."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fewshotgait")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"
