"""The suite's warning gate (pyproject.toml, [tool.pytest.ini_options] filterwarnings): a
DeprecationWarning, PendingDeprecationWarning or FutureWarning attributed to this project's code is an
error, so a test that makes this code use something deprecated fails.

A warning is attributed to the module of the frame its warner names with stacklevel (1: the warner's
own, 2: its caller's, ...); the module field of a filter is matched against that module's name. The
functions below are compiled as code of the module they are given, to put frames of either side on
the stack.
"""
from __future__ import annotations

import sys
import warnings

import pytest

CATEGORIES = [DeprecationWarning, PendingDeprecationWarning, FutureWarning]


@pytest.fixture(autouse=True)
def _configured_filters_only(request):
    # pytest puts -W after the configured filters, and with PYTHONWARNINGS (or python -W) set it no longer
    # shows every DeprecationWarning: either way these tests would check other filters than the gate.
    if request.config.getoption("pythonwarnings") or sys.warnoptions:
        pytest.skip("-W or PYTHONWARNINGS changes the configured filters")


def function_of(module: str, source: str):
    """The one function that `source` defines, compiled as code of module `module`."""
    namespace = {"__name__": module}
    exec(compile(source, f"<{module}>", "exec"), namespace)
    (function,) = (v for k, v in namespace.items() if callable(v) and not k.startswith("__"))
    return function


def warner(module: str, stacklevel: int):
    """A deprecated function of `module`, warning as libraries do."""
    return function_of(module, "import warnings as _w\n"
                               "def deprecated(category):\n"
                               f"    _w.warn('deprecated, to be removed', category, stacklevel={stacklevel})\n")


def caller(module: str):
    """A function of `module` that calls what it is given."""
    return function_of(module, "def call(function, category):\n    function(category)\n")


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("module", ["fewshotgait.workflows.export", "fewshotgait", "fewshotgait_methods.maml",
                                    "fewshotgait_suites"])
def test_a_deprecation_in_this_code_is_an_error(module, category):
    with pytest.raises(category, match="deprecated, to be removed"):
        warner(module, stacklevel=1)(category)


@pytest.mark.parametrize("category", CATEGORIES)
def test_a_library_deprecation_that_names_this_code_as_the_caller_is_an_error(category):
    # As torch.onnx.export(dynamo=False) warns (stacklevel=2), called from fewshotgait/workflows/export.py.
    with pytest.raises(category, match="deprecated, to be removed"):
        caller("fewshotgait.workflows.export")(warner("torch.onnx", stacklevel=2), category)


def test_other_code_only_warns():
    """The gate is this project's: the same warning attributed to a library, or a library's warning
    attributed to itself though this code called it (as torch.jit.trace's is), stays a warning."""
    with warnings.catch_warnings(record=True) as seen:  # the configured filters, recording what they let through
        caller("torch.onnx.utils")(warner("torch.onnx", stacklevel=2), DeprecationWarning)
        caller("fewshotgait.workflows.export")(warner("torch.jit._trace", stacklevel=1), DeprecationWarning)
    assert [(w.category, w.filename) for w in seen] == [(DeprecationWarning, "<torch.onnx.utils>"),
                                                        (DeprecationWarning, "<torch.jit._trace>")]
