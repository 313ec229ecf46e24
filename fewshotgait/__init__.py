"""fewshotgait: benchmark few-shot adaptation methods for soft-sensor gait estimation.

The Python API (fewshotgait.api, `docs/PYTHON_API.md`) is imported on first use, so that
`import fewshotgait` and `fewshotgait --help` stay light (no torch).
"""
from fewshotgait.version import __version__

API = ("simulate", "load_recordings", "run_suite", "load_run", "summary", "Run")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    if name in API:
        from fewshotgait import api

        return getattr(api, name)
    raise AttributeError(f"module 'fewshotgait' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(API))
