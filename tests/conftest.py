"""Shared fixtures: a tiny hand-made dataset whose every value is known."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fewshotgait.data.schema import Dataset, Trial

# The tests' runs compute in the test process unless a test names an executor: --executor auto (the
# default) would start a process pool per run, and monkeypatched code does not reach pool workers.
# The default layout itself is tested in test_executors.py and test_auto_executor.py.
os.environ["FEWSHOTGAIT_EXECUTOR"] = "local"

CHANNELS = ("hip_l", "hip_r", "knee_l", "knee_r")


def make_trial(subject: str, trial: str, frames: int, mode: int, seed: int) -> Trial:
    rng = np.random.default_rng(seed)
    return Trial(
        subject=subject, trial=trial,
        signals=rng.normal(size=(frames, len(CHANNELS))).astype(np.float32),
        mode=np.full(frames, mode, dtype=np.int8),
        phase=(np.arange(frames) // 25 % 4).astype(np.int8),
        incline_deg=np.full(frames, [0.0, 5.0, -5.0, 32.7, -32.7][mode], dtype=np.float32),
        speed_mps=np.full(frames, 1.1, dtype=np.float32),
        time_s=np.arange(frames) / 100.0,
    )


@pytest.fixture
def tiny_dataset() -> Dataset:
    trials = [make_trial(f"S0{s}", f"T{t}", 300 + 37 * t, mode=(s + t) % 5, seed=10 * s + t)
              for s in range(1, 4) for t in range(3)]
    return Dataset(name="tiny", fs_hz=100.0, channels=CHANNELS, trials=trials, metadata={"note": "test"})


@pytest.fixture
def cli():
    from fewshotgait.cli import main

    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(main, [str(a) for a in args], catch_exceptions=False)

    return invoke


@pytest.fixture
def harness_dataset() -> Dataset:
    """Long enough trials for 3.5 s of calibration plus evaluation (window 50)."""
    trials = [make_trial(f"S0{s}", f"T{t}", 800 + 50 * t, mode=t % 5, seed=100 * s + t)
              for s in range(1, 4) for t in range(4)]
    return Dataset(name="harness", fs_hz=100.0, channels=CHANNELS, trials=trials)


@pytest.fixture
def one_torch_thread():
    """Tiny models: one thread is fastest, and immune to oversubscription when tests share cores
    (modules opt in with pytestmark = pytest.mark.usefixtures("one_torch_thread"))."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def recordings(tmp_path, harness_dataset):
    """The harness dataset (3 subjects x 4 trials) written as a recordings directory, so that the
    command-line tests stay quick."""
    from fewshotgait.data.recordings import write_recordings

    write_recordings(harness_dataset, tmp_path / "rec")
    return tmp_path / "rec"


def fake_distribution(site: Path, name: str, entry_points: dict[str, str], module: str | None = None,
                      source: str = "") -> None:
    """A throw-away installed distribution: a dist-info with entry_points.txt on a sys.path entry."""
    info = site / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[fewshotgait.methods]\n{lines}\n")
    if module:
        (site / f"{module}.py").write_text(source)


@pytest.fixture(autouse=True)
def isolated_tuned_dir(tmp_path_factory, monkeypatch):
    """`run` picks up tuned learning rates registered in results/tuned/ (or $FEWSHOTGAIT_TUNED_DIR):
    point every test, and the commands it starts, at an empty folder instead."""
    monkeypatch.setenv("FEWSHOTGAIT_TUNED_DIR", str(tmp_path_factory.mktemp("tuned")))


REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"


def doc_block(page: str, heading: str, language: str = "python") -> str:
    """The first ```language block under the `heading` line of docs/`page`."""
    text = (DOCS / page).read_text(encoding="utf-8")
    section = text[text.index(heading + "\n"):]
    start = section.index(f"```{language}\n") + len(language) + 4
    return section[start:section.index("```\n", start)]


@pytest.fixture(scope="session")
def api_example_run(tmp_path_factory):
    """The Python API example of docs/PYTHON_API.md, run once in an empty folder: its namespace
    (data, run, ...)."""
    import contextlib
    import io
    import os

    where = tmp_path_factory.mktemp("api-example")
    previous = os.getcwd()
    namespace: dict = {}
    os.chdir(where)
    try:
        with contextlib.redirect_stdout(io.StringIO()) as printed:
            source = doc_block("PYTHON_API.md", "# The Python API")
            exec(compile(source, "docs/PYTHON_API.md (the example)", "exec"), namespace)
    finally:
        os.chdir(previous)
    namespace["printed"] = printed.getvalue()
    namespace["where"] = where
    return namespace


def stored_manifest(config, schema: int = 2, drop=(), fingerprint: str = "0123456789abcdef") -> dict:
    """The manifest a run folder written under `schema` would hold for `config` (a config.Config), less
    the keys in `drop` (paths such as ("run", "device")): what a folder written before a key existed
    holds. fewshotgait.results.run_folder.identities reads it as `run` does."""
    import copy

    tables = copy.deepcopy(config.to_dict())
    for path in drop:
        table = tables
        for part in path[:-1]:
            table = table[part]
        del table[path[-1]]
    return {"schema_version": schema, "config": tables, "data": {"fingerprint": fingerprint}}
