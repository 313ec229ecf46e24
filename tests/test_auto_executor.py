"""--executor auto, the default: what it chooses on each kind of machine, and the one-line refusal of
a bad $FEWSHOTGAIT_EXECUTOR. (That the default layout gives the local records is in
test_executors.py, on the quick suite with every method.)"""
from __future__ import annotations

import pytest

from fewshotgait.errors import ConfigError
from fewshotgait.harness import executors
from fewshotgait.harness.executors import ProcessExecutor, RayExecutor, auto_executor, make_executor


@pytest.fixture
def machine(monkeypatch):
    """A machine of `cores` cores, with or without a GPU torch can see, and no $FEWSHOTGAIT_EXECUTOR."""
    monkeypatch.delenv("FEWSHOTGAIT_EXECUTOR", raising=False)

    def make(cores: int, gpu: bool = False):
        monkeypatch.setattr(executors, "usable_cores", lambda: cores)
        monkeypatch.setattr(executors.torch.cuda, "is_available", lambda: gpu)
    return make


@pytest.mark.parametrize("cores, gpu, device, expected", [
    (2, False, "cpu", "processes"),   # this machine: one one-thread worker per core
    (16, False, None, "processes"),
    (1, False, "cpu", "local"),       # a pool of one only adds a process
    (16, True, "cuda", "local"),      # workers would share the GPU, each with a context of its own
    (16, True, None, "local"),        # run.device not known yet: CUDA if torch sees it
    (16, True, "cpu", "processes"),   # --device cpu on a GPU machine: the cores again
])
def test_auto_chooses_by_cores_and_device(machine, cores, gpu, device, expected):
    machine(cores, gpu)
    assert auto_executor(device) == expected


def test_auto_pool_has_one_worker_per_usable_core(machine):
    machine(6)
    pool = make_executor("auto", device="cpu")
    assert isinstance(pool, ProcessExecutor) and pool.workers == 6
    assert make_executor("auto", workers=3, device="cpu").workers == 3  # --workers still counts
    assert make_executor("auto", device="cuda") is None  # the local executor


def test_auto_with_an_address_is_ray(machine):
    machine(4)
    ray = make_executor("auto", address="10.0.0.1:6379", device="cpu")
    assert isinstance(ray, RayExecutor) and ray.address == "10.0.0.1:6379"


def test_the_environment_names_another_default(machine, monkeypatch):
    machine(8)
    monkeypatch.setenv("FEWSHOTGAIT_EXECUTOR", "local")
    assert make_executor("auto", device="cpu") is None
    # An explicit --executor wins over the environment.
    assert isinstance(make_executor("processes", workers=2), ProcessExecutor)


@pytest.mark.parametrize("value", ["pool", "auto"])
def test_a_bad_environment_value_is_one_line(machine, monkeypatch, value):
    machine(8)
    monkeypatch.setenv("FEWSHOTGAIT_EXECUTOR", value)
    with pytest.raises(ConfigError, match=r"^\$FEWSHOTGAIT_EXECUTOR: unknown executor") as error:
        make_executor("auto", device="cpu")
    assert "\n" not in str(error.value)


def test_the_cli_refuses_a_bad_environment_value_with_exit_2(cli, monkeypatch, tmp_path):
    monkeypatch.setenv("FEWSHOTGAIT_EXECUTOR", "pool")
    out = tmp_path / "run"
    result = cli("run", "--suite", "quick", "--set", "run.folds=['S01']", "--out", out)
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "fewshotgait: error: $FEWSHOTGAIT_EXECUTOR: unknown executor 'pool' (expected one of local, processes, ray)"]
    assert not out.exists()  # refused before the folder was made
