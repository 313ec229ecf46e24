"""fewshotgait: benchmark few-shot adaptation methods for soft-sensor gait estimation."""
from .version import __version__

__all__ = ["__version__"]
