"""fewshotgait: benchmark few-shot adaptation methods for soft-sensor gait estimation.

The Python API (fewshotgait.api, README "Python API") is imported on first use, so that
`import fewshotgait` and `fewshotgait --help` stay light (no torch).
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fewshotgait")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"

API = ("simulate", "load_recordings", "run_suite", "load_run", "summary", "Run")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    if name in API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'fewshotgait' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(API))
