"""Executors: a process pool and a local Ray instance give the local executor's records exactly.

The comparison runs the quick suite, all ten built-in methods, with smaller budgets (it compares how the
cells are computed, not what the budgets give). The driver runs with two torch threads, no
OMP_NUM_THREADS in its environment, and --threads auto (its own count, which every worker must then
use): that is where Ray used to compute differently (it set each task's thread count to its
num_cpus, 1), and a driver with one thread could not show it. The default count (1) is checked too.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import fake_distribution
from test_harness import metric_view

from fewshotgait.results.run_folder import RunFolder

TINY = Path(__file__).resolve().parent / "suites" / "tiny.toml"
METHODS = ["maml", "fomaml", "ri", "de", "tl", "sft", "anil", "metasgd", "reptile", "maml_lslr"]
QUICK = ["--suite", "quick", "--seed", "5",
         "--set", "maml.meta_epochs=1", "--set", "fomaml.meta_epochs=1", "--set", "maml.bn_stat_windows=2000",
         "--set", "fomaml.bn_stat_windows=2000", "--set", "supervised.max_epochs=1",
         "--set", "supervised.samples_per_epoch=1000", "--set", "supervised.bn_stat_windows=2000",
         "--set", "supervised.validation_windows=1000",
         # The four methods after MAML too: their learned step sizes travel in the artifacts' buffers.
         "--set", f"run.methods={METHODS!r}",
         *[item for name in ("anil", "metasgd", "reptile", "maml_lslr")
           for item in ("--set", f"{name}.meta_epochs=1", "--set", f"{name}.bn_stat_windows=2000")]]
THREADS = 2
# The command line with the driver's thread count fixed, whatever the machine's core count.
DRIVER = f"import sys, torch; torch.set_num_threads({THREADS}); from fewshotgait.cli import main; sys.exit(main())"

DIES = '''
import os
from fewshotgait.training import Method
from fewshotgait.training import finetune, random_init


class DiesOnS03(Method):
    name = "dies"
    description = "kills its worker process when adapting to S03"
    default_lr = 1e-3
    pretraining = "dies"
    settings_section = "dies"
    settings_defaults = {}

    def pretrain(self, context):
        pretrained = random_init(context)
        pretrained.info["train"] = sorted({t.subject for t in context.tasks})
        return pretrained

    def adapt(self, pretrained, calibration, steps, lr, seed, finetuning):
        if os.environ.get("FEWSHOTGAIT_TEST_DIE") == "1" and "S03" not in pretrained.info["train"]:
            os._exit(3)
        return finetune(pretrained, calibration, steps, lr, bn="calibration")
'''


def fewshotgait(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=600, cwd=cwd)


def quick_run(out: Path, *executor: str, driver_threads: int = THREADS, threads: str | None = "auto",
              default_executor: str | None = "local", log: list | None = None) -> list[dict]:
    """The quick run's records. threads: its --threads ("auto": the driver's own count, which every
    executor must then compute with; None: the default). default_executor: what --executor auto
    chooses ($FEWSHOTGAIT_EXECUTOR; None: the machine's default layout). log: gets the stderr."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "FEWSHOTGAIT_EXECUTOR")}
    if default_executor:
        env["FEWSHOTGAIT_EXECUTOR"] = default_executor
    # Idle OpenMP threads sleep instead of spinning: on a loaded machine 2 spinning threads per
    # process run many times slower. No arithmetic changes, and every executor gets it.
    env.update(RAY_ENABLE_UV_RUN_RUNTIME_ENV="0", OMP_WAIT_POLICY="PASSIVE")
    driver = DRIVER.replace(f"set_num_threads({THREADS})", f"set_num_threads({driver_threads})")
    thread_args = ["--threads", threads] if threads is not None else []
    proc = subprocess.run([sys.executable, "-c", driver, "run", *QUICK, *thread_args, *executor, "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=1200)
    assert proc.returncode == 0, proc.stderr
    if log is not None:
        log.append(proc.stderr)
    manifest = RunFolder(out).read_manifest()
    assert manifest["machine"]["torch_threads"] == driver_threads  # the driver's own count
    return RunFolder(out).read_records()


@pytest.fixture(scope="module")
def local_records(tmp_path_factory):
    records = quick_run(tmp_path_factory.mktemp("local") / "run")
    assert {r["method"] for r in records} == set(METHODS)
    # No cell failed. Under the summed-loss default, TL at its stated lr diverges on this suite (the
    # step-rule study): its diverged records, with the bound each crossed, must be identical on every
    # executor too, and metric_view compares them with the rest.
    statuses = {r["status"] for r in records}
    assert "ok" in statuses and statuses <= {"ok", "diverged"}
    return metric_view(records)


def test_process_pool_gives_the_local_records(tmp_path, local_records):
    out = tmp_path / "run"
    assert metric_view(quick_run(out, "--executor", "processes", "--workers", "2")) == local_records
    # Each artifact was computed once (by a worker) and saved by the driver: per fold, one each of
    # MAML, FOMAML, RI, the supervised model that DE, TL and SFT share, ANIL, Meta-SGD, Reptile, LSLR.
    kinds = sorted(p.name.split("-")[0] for p in (out / "artifacts").glob("*.pt"))
    assert kinds == sorted(["maml", "fomaml", "ri", "supervised", "anil", "metasgd", "reptile", "maml_lslr"] * 4)


def test_ray_gives_the_local_records(tmp_path, local_records):
    if os.environ.get("CI") != "true":
        pytest.importorskip("ray")  # CI installs the [ray] extra, so there this cannot skip
    assert metric_view(quick_run(tmp_path / "run", "--executor", "ray", "--workers", "2")) == local_records


def test_run_threads_is_the_count_every_executor_computes_with(tmp_path):
    """--threads 1 and the default (run.threads = 1) from a driver whose own count is 2 give, in process
    and on a pool, the records of a driver that has one thread of its own (as OMP_NUM_THREADS=1 gave
    before the setting existed). The default executor on a CPU with several cores is that pool, one
    worker per core (docs/PERFORMANCE.md, "Executors and threads")."""
    from fewshotgait.harness.executors import usable_cores

    truth = metric_view(quick_run(tmp_path / "own-one", driver_threads=1))
    assert metric_view(quick_run(tmp_path / "local", "--threads", "1", threads=None)) == truth
    log = []
    default = tmp_path / "default"
    assert metric_view(quick_run(default, threads=None, default_executor=None, log=log)) == truth
    assert RunFolder(default).read_manifest()["config"]["run"]["threads"] == 1
    cores = usable_cores()
    if cores >= 2:
        assert f"executor: a local process pool (processes), {cores} workers, 1 torch thread each" in log[0], log[0]
    else:  # one core: the default is this process, so the pool is checked by name
        assert "executor: this process (local), 1 torch thread " in log[0], log[0]
        pool = tmp_path / "pool"
        assert metric_view(quick_run(pool, "--executor", "processes", "--workers", "2", threads=None)) == truth


def test_the_threads_scope_sets_the_count_for_its_duration_only():
    import torch

    from fewshotgait.engine.device import threads

    before = torch.get_num_threads()
    with threads(before + 1):
        assert torch.get_num_threads() == before + 1
        with threads("auto"):  # the process's count, which is now the outer one's
            assert torch.get_num_threads() == before + 1
    assert torch.get_num_threads() == before


def test_every_job_applies_the_drivers_compute_environment():
    import torch

    from fewshotgait.harness.executors import apply_compute_environment, compute_environment

    before = compute_environment()
    try:
        wanted = {**before, "threads": before["threads"] + 1, "flush_denormal": not before["flush_denormal"]}
        apply_compute_environment(wanted)
        assert torch.get_num_threads() == wanted["threads"]
        # Flush-to-zero, measured independently: 1e-40 is below float32's smallest normal number.
        assert (float(torch.tensor([1e-20]) * torch.tensor([1e-20])) == 0.0) == wanted["flush_denormal"]
        assert compute_environment() == wanted
    finally:
        apply_compute_environment(before)
    assert compute_environment() == before


def test_a_dying_worker_is_retried_then_reported(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    fake_distribution(site, "dies", {"dies": "dies_plugin:DiesOnS03"}, "dies_plugin", DIES)
    out = tmp_path / "run"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['dies','de']", "--set", "run.folds=['S01','S03']",
                       "--set", "run.repeats=1", "--executor", "processes", "--workers", "2", "--out", out,
                       env={"PYTHONPATH": str(site), "FEWSHOTGAIT_TEST_DIE": "1"})
    assert proc.returncode == 1, proc.stderr
    records = RunFolder(out).read_records()
    failed = [r for r in records if r["status"] == "failed"]
    assert [(r["fold"], r["method"]) for r in failed] == [("S03", "dies")]
    assert "worker failed" in failed[0]["error"]
    assert {(r["fold"], r["method"]) for r in records if r["status"] == "ok"} == {("S01", "dies"), ("S01", "de"),
                                                                                 ("S03", "de")}


def test_a_pool_computes_each_artifacts_cells_before_the_next_pretraining(tmp_path):
    # One worker makes the order deterministic: pre-train, that artifact's cells, the next
    # pre-training. A pool that queued every pre-training first (as it did) logs no record until the
    # last artifact: on the paper suite, none for its first 77 minutes (2026-12-24).
    out = tmp_path / "run"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['maml','de','tl']",
                       "--set", "run.folds=['S01','S02']", "--set", "run.repeats=1",
                       "--executor", "processes", "--workers", "1", "--out", out)
    assert proc.returncode == 0, proc.stderr
    events = [("pretrained", line.split()[1]) if line.startswith("pre-trained ") else ("cell", line.split()[1:3])
              for line in proc.stderr.splitlines()
              if line.startswith("pre-trained ") or line.endswith("(done on a worker)")]
    kinds = [kind for kind, _ in events]
    # Two folds, two artifacts each (MAML's, and the supervised one DE and TL share): 4 pre-trainings, 6 cells.
    assert kinds.count("pretrained") == 4 and kinds.count("cell") == 6, proc.stderr
    # Each artifact is followed at once by the cells it unlocks: 1 for MAML's, 2 for the shared one.
    runs, count = [], None
    for kind in kinds:
        if kind == "pretrained":
            if count is not None:
                runs.append(count)
            count = 0
        else:
            count += 1
    runs.append(count)
    assert sorted(runs) == [1, 1, 2, 2], proc.stderr
    # And the cells are those of the fold just pre-trained.
    fold = None
    for kind, value in events:
        if kind == "pretrained":
            fold = next(part for part in ("S01", "S02") if part in value)
        else:
            assert value[0] == fold, proc.stderr
    assert {(r["fold"], r["method"]) for r in RunFolder(out).read_records()} == {
        (f, m) for f in ("S01", "S02") for m in ("maml", "de", "tl")}


# ------------------------------------------------------------------------------ Ray across machines
# A cluster of two nodes on this machine (ray.cluster_utils.Cluster: two raylets, each with its own
# workers and object store, as two machines would have), joined by the driver with --address.


@pytest.fixture(scope="module")
def two_nodes():
    if os.environ.get("CI") != "true":
        pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    # Each node holds one task of the driver's THREADS threads at a time (num_cpus follows them).
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": THREADS})
    cluster.add_node(num_cpus=THREADS)
    cluster.wait_for_nodes()
    try:
        yield cluster
    finally:
        cluster.shutdown()


def test_a_two_node_ray_cluster_gives_the_local_records(tmp_path, local_records, two_nodes):
    import json

    out = tmp_path / "run"
    records = quick_run(out, "--executor", "ray", "--address", two_nodes.address, "--workers", "2")
    assert metric_view(records) == local_records
    report = json.loads((out / "nodes.json").read_text())
    assert len(report["nodes"]) == 2 and report["differences"] == {} and report["allowed"] == []


def another_version_installed(site: Path) -> None:
    """A site folder whose fewshotgait reads as version 9.9 (its own dist-info, found before the
    real one; the same entry points, so the methods are still there). Ray puts the driver's working
    folder first on its workers' path, so the driver runs outside the checkout (whose egg-info would
    be found first)."""
    from importlib.metadata import distribution

    info = site / "fewshotgait-9.9.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fewshotgait\nVersion: 9.9\n")
    (info / "entry_points.txt").write_text(distribution("fewshotgait").read_text("entry_points.txt") or "")


def test_a_node_with_another_version_is_refused_in_one_line_or_run_by_name(tmp_path, two_nodes):
    import json

    site = tmp_path / "site"
    another_version_installed(site)
    node = two_nodes.add_node(num_cpus=THREADS, env_vars={"PYTHONPATH": str(site)})
    two_nodes.wait_for_nodes()
    small = ["run", "--suite", TINY, "--set", "run.methods=['de', 'ri']", "--set", "run.folds=['S01']",
             "--set", "run.repeats=1", "--executor", "ray", "--address", two_nodes.address, "--workers", "2"]
    env = {"RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}
    elsewhere = tmp_path / "driver"
    elsewhere.mkdir()
    try:
        refused = fewshotgait(*small, "--out", tmp_path / "refused", env=env, cwd=elsewhere)
        assert refused.returncode == 2, refused.stderr
        lines = [line for line in refused.stderr.splitlines() if line.strip()]
        assert "Traceback" not in refused.stderr
        assert any("fewshotgait" in line and "9.9 on the node" in line and "FEWSHOTGAIT_RAY_ALLOW_DIFFERENCES" in line
                   for line in lines), refused.stderr
        assert not RunFolder(tmp_path / "refused").read_records()  # nothing computed
        # Named, the difference is accepted and recorded.
        allowed = fewshotgait(*small, "--out", tmp_path / "allowed",
                              env={**env, "FEWSHOTGAIT_RAY_ALLOW_DIFFERENCES": "fewshotgait"}, cwd=elsewhere)
        assert allowed.returncode == 0, allowed.stderr
        report = json.loads((tmp_path / "allowed" / "nodes.json").read_text())
        assert report["allowed"] == ["fewshotgait"] and len(report["nodes"]) == 3
        (diff,) = report["differences"].values()
        assert diff == {"fewshotgait": [report["driver"]["fewshotgait"], "9.9"]}
        assert {r["status"] for r in RunFolder(tmp_path / "allowed").read_records()} == {"ok"}
        bad = fewshotgait(*small, "--out", tmp_path / "bad", env={**env, "FEWSHOTGAIT_RAY_ALLOW_DIFFERENCES": "gpu"},
                          cwd=elsewhere)
        assert bad.returncode == 2 and "unknown gpu" in bad.stderr and "Traceback" not in bad.stderr
    finally:
        two_nodes.remove_node(node)


def test_the_node_check_names_each_difference():
    from fewshotgait.errors import ConfigError
    from fewshotgait.harness.nodes import judge, node_facts

    here = node_facts()
    same = judge(here, {"a" * 16: dict(here)}, ())
    assert same["differences"] == {}
    other = {**here, "torch": "0.0.1", "cpu_flags": [f for f in here["cpu_flags"] if f != here["cpu_flags"][0]]}
    with pytest.raises(ConfigError) as refused:
        judge(here, {"b" * 16: other}, ("torch",))
    message = str(refused.value)
    assert "\n" not in message and "CPU flags differ" in message and "0.0.1" not in message  # torch: allowed
    report = judge(here, {"b" * 16: other}, ("torch", "cpu_flags"))
    assert set(report["differences"]["b" * 16]) == {"torch", "cpu_flags"}
