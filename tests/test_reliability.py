"""What happens when things go wrong: bad input, misbehaving plugins, divergence, interruptions."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import fake_distribution

from fewshotgait.data.recordings import write_recordings
from fewshotgait.results.run_folder import RunFolder

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "tests" / "suites" / "tiny.toml"

MISBEHAVING = '''
import torch
from fewshotgait.training import Method
from fewshotgait.model import Outputs
from fewshotgait.training import random_init


class Raises(Method):
    name = "raises"
    description = "raises inside adapt"
    default_lr = 1e-3
    pretraining = "misbehaving"
    settings_section = "misbehaving"
    settings_defaults = {}

    def pretrain(self, context):
        return random_init(context)

    def adapt(self, pretrained, calibration, steps, lr, seed, finetuning):
        raise ValueError("adapt exploded")


class NaNs(Raises):
    description = "predicts NaN"

    def adapt(self, pretrained, calibration, steps, lr, seed, finetuning):
        def predict(x):
            n = len(x)
            return Outputs(torch.full((n, 5), float("nan")), torch.full((n, 4), float("nan")),
                           torch.full((n,), float("nan")))
        return [predict] * (steps + 1)
'''


def fewshotgait(*args, env_extra=None, **kwargs):
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, env=env, **kwargs)


def one_line_exit_2(proc):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fewshotgait: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


@pytest.fixture
def plugins(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    fake_distribution(site, "kaput", {"kaput": "kaput_plugin:X"}, "kaput_plugin", "raise ImportError('no such thing')\n")
    fake_distribution(site, "shapeless", {"shapeless": "shapeless_plugin:Thing"}, "shapeless_plugin",
                      "class Thing:\n    pass\n")
    fake_distribution(site, "misbehaving", {"raises": "misbehaving:Raises", "nans": "misbehaving:NaNs"},
                      "misbehaving", MISBEHAVING)
    return {"PYTHONPATH": str(site)}


def test_misbehaving_plugins_fail_their_cells_only(plugins, tmp_path):
    out = tmp_path / "out"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['kaput','shapeless','raises','nans','de']",
                       "--set", "run.folds=['S01']", "--set", "run.repeats=1", "--out", out, env_extra=plugins)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    records = RunFolder(out).read_records()
    by_method = {}
    for r in records:
        by_method.setdefault(r["method"], []).append(r)
    assert all(r["status"] == "ok" for r in by_method["de"]) and len(by_method["de"]) > 1
    errors = {m: by_method[m][0]["error"] for m in ("kaput", "shapeless", "raises", "nans")}
    assert all(by_method[m][0]["status"] == "failed" and len(by_method[m]) == 1 for m in errors)
    assert "ImportError: no such thing" in errors["kaput"]
    assert "does not satisfy the Method interface" in errors["shapeless"]
    assert "ValueError: adapt exploded" in errors["raises"]
    assert "non-finite predictions" in errors["nans"]
    assert "4 cell(s) failed" in proc.stderr
    # report shows failed cells as such, never as numbers
    report = fewshotgait("report", out, "--no-files", env_extra=plugins)
    assert report.returncode == 0
    assert "Failed cells (4)" in report.stdout and "adapt exploded" in report.stdout
    tables = json.loads(fewshotgait("report", out, "--format", "json", "--no-files", env_extra=plugins).stdout)
    assert tables["failed"] == 4
    assert set(tables["tables"]["s2"]["methods"]) == {"de"}


def test_a_diverging_fine_tune_is_recorded_as_diverged(tmp_path):
    out = tmp_path / "out"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['tl']", "--set", "tl.lr=1e12",
                       "--set", "run.folds=['S01']", "--set", "run.repeats=1", "--out", out)
    assert proc.returncode == 0, proc.stderr
    records = RunFolder(out).read_records()
    assert {r["status"] for r in records if r["steps"] == 0} == {"ok"}
    diverged = [r for r in records if r["status"] == "diverged"]
    assert diverged and all(r["steps"] > 0 and r["metrics"] is None for r in diverged)
    assert "Diverged fine-tuning" in proc.stdout
    # One line per method says what to do, at the end of `run` and in the HTML report.
    line = (f"tl: {len(diverged)} points diverged at lr 1e+12; select its lr on inner folds with"
            f" `fewshotgait tune-lr --method tl --suite {TINY}`")
    assert line in proc.stdout.replace("\n", " ") or line in " ".join(proc.stdout.split())
    assert fewshotgait("report", out, "--format", "html").returncode == 0
    page = (out / "report.html").read_text()
    assert "tl: " + f"{len(diverged)} points diverged at lr 1e+12" in page and "fewshotgait tune-lr --method tl" in page


@pytest.fixture
def broken_recordings(tmp_path, harness_dataset):
    directory = tmp_path / "broken"
    write_recordings(harness_dataset, directory)
    lines = (directory / "S02.csv").read_text().splitlines()
    lines[5] = lines[5].replace("G", "X", 1)
    (directory / "S02.csv").write_text("\n".join(lines) + "\n")
    return directory


BAD_RUNS = {
    "unknown suite": (["--suite", "S9"], "unknown suite 'S9'"),
    "unknown method": (["--set", "run.methods=['xyz']"], "unknown method 'xyz'"),
    "unknown key": (["--set", "grid.stepz=[1]"], "unknown key 'grid.stepz'"),
    "wrong type": (["--set", "run.repeats=two"], "expected an integer"),
    "negative steps": (["--set", "grid.steps=[-1,2]"], "grid.steps"),
    "zero repeats": (["--set", "run.repeats=0"], "run.repeats: must be at least 1"),
    "calibration no trial can serve": (["--set", "grid.calibration_seconds=[60.0]"], "no trial is long enough for 60.0 s"),
    "window longer than every trial": (["--set", "data.window=100000"], "shorter than one window"),
    "data pointing at nothing": (["--data", "/nonexistent/recordings"], "/nonexistent/recordings: no such directory"),
    "unknown protocol": (["--set", "run.protocol=both"], "run.protocol"),
    # What bash leaves of --set run.folds=['S01','S02'] unquoted: never taken as a string.
    "unquoted list": (["--set", "run.folds=[S01,S02]"], "starts like a TOML list or table but is not valid TOML"),
    "broken table": (["--set", "supervised={max_epochs=}"], "quote strings inside it and the whole argument"),
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_bad_run_input_is_one_line_and_writes_nothing(tmp_path, case):
    args, expected = BAD_RUNS[case]
    if "--suite" not in args:
        args = ["--suite", TINY, *args]
    out = tmp_path / "out"
    line = one_line_exit_2(fewshotgait("run", *args, "--out", out))
    assert expected in line
    assert not out.exists()


def test_broken_recording_is_one_line_and_writes_nothing(tmp_path, broken_recordings):
    out = tmp_path / "out"
    line = one_line_exit_2(fewshotgait("run", "--suite", TINY, "--data", broken_recordings, "--out", out))
    assert "S02.csv" in line and "unknown label" in line
    assert not out.exists()


def test_unknown_report_format_and_missing_run(tmp_path):
    one_line_exit_2(fewshotgait("report", tmp_path, "--format", "docx"))
    assert "no manifest.json" in one_line_exit_2(fewshotgait("report", tmp_path / "nothing"))


def test_unwritable_results_folder_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    line = one_line_exit_2(fewshotgait("run", "--suite", TINY, "--set", "run.methods=['de']", "--out", blocker / "out"))
    assert "cannot write the results folder" in line


def test_same_seed_same_records(tmp_path, harness_dataset):
    from test_harness import harness_for, metric_view

    first, folder_a = harness_for(tmp_path, harness_dataset, ["run.methods=['maml','tl']", "run.folds=['S02']"], "a")
    first.run_cells()
    second, folder_b = harness_for(tmp_path, harness_dataset, ["run.methods=['maml','tl']", "run.folds=['S02']"], "b")
    second.run_cells()
    assert metric_view(folder_a.read_records()) == metric_view(folder_b.read_records())
    third, folder_c = harness_for(tmp_path, harness_dataset, ["run.methods=['maml','tl']", "run.folds=['S02']",
                                                              "run.seed=1"], "c")
    third.run_cells()
    assert metric_view(folder_a.read_records()) != metric_view(folder_c.read_records())


@pytest.mark.parametrize("sig,after_cells", [(signal.SIGINT, 1), (signal.SIGKILL, 2), (signal.SIGTERM, 1)])
def test_interrupt_then_resume_equals_uninterrupted(tmp_path, harness_dataset, sig, after_cells):
    from test_harness import start_then_wait_for_cells

    recordings = tmp_path / "rec"
    write_recordings(harness_dataset, recordings)
    # Six repeats: the signal comes once the first cells are written, with 34 or more of the 36 cells
    # still to run, so a watcher that a loaded machine schedules late still signals mid-run (with 2
    # repeats it once came too late).
    common = ["run", "--suite", TINY, "--data", recordings, "--set", "run.methods=['de','tl']",
              "--set", "run.repeats=6"]
    reference = fewshotgait(*common, "--out", tmp_path / "ref")
    assert reference.returncode == 0, reference.stderr
    out = tmp_path / "cut"
    proc = start_then_wait_for_cells(common, out, after_cells, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate()
    from fewshotgait.results.run_folder import LOCK

    assert (out / LOCK).exists()  # a killed run leaves its lock file: the resume below is not blocked by it
    total = RunFolder(tmp_path / "ref").completed_cells()
    assert len(total) == 3 * 2 * 6 and 0 < len(RunFolder(out).completed_cells()) < len(total), \
        "the signal should land mid-run"
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err
    if sig == signal.SIGTERM:
        assert proc.returncode == 143 and "terminated (SIGTERM)" in err and "Traceback" not in err
    assert fewshotgait("report", out, "--no-files").returncode == 0  # readable, no torn record
    resumed = fewshotgait(*common, "--out", out)
    assert resumed.returncode == 0, resumed.stderr
    from test_harness import metric_view

    assert metric_view(RunFolder(out).read_records()) == metric_view(RunFolder(tmp_path / "ref").read_records())


def children_of(pid: int) -> set[int]:
    """The processes whose parent is `pid` (Linux /proc)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.add(int(entry.name))
    return found


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def alive(pids: set[int]) -> set[int]:
    out = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.add(pid)
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc to find the pool's workers")
@pytest.mark.parametrize("sig, when", [(signal.SIGTERM, "computing"), (signal.SIGKILL, "computing"),
                                       (signal.SIGTERM, "starting")])
def test_a_stopped_driver_leaves_no_pool_worker_computing(tmp_path, sig, when):
    """Before, a driver stopped with SIGTERM or SIGKILL left its pool workers computing their jobs
    (minutes of a meta-training nobody would read) on the cores the re-run needs. Now SIGTERM ends
    the run cleanly (exit 143, workers terminated) and a worker whose driver is gone exits on its own.
    "starting": the signal comes while the driver writes a new worker's start-up data into its pipe,
    which left that worker a truncated pickle and its traceback on the terminal (6 times in 6 before
    the driver held signals back around a spawn)."""
    import time

    # Pre-training long enough that both workers are inside a job when the signal comes.
    args = ["run", *TINY_DE[:2], "--set", "run.methods=['maml','fomaml']", "--set", "run.folds=['S01']",
            "--set", "maml.meta_epochs=400", "--set", "fomaml.meta_epochs=400",
            "--executor", "processes", "--workers", "2", "--out", tmp_path / "run"]
    proc = subprocess.Popen([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 300
    workers: set[int] = set()
    while len(workers) < 2:  # the spawned pool, less the resource tracker (which exits with the driver)
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the pool never started"
        workers = {p for p in children_of(proc.pid)
                   if "spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")
                   and "resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")}
        time.sleep(0.2)
    # Each worker has computed for 3 s of CPU: it has its job (a signal while the driver still writes a
    # worker's start-up data into its pipe would leave that worker a truncated pickle to complain about).
    while when == "computing" and min(cpu_seconds(p) for p in workers) < 3:
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the workers never started computing"
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before the signal: make its pre-training longer"
    os.kill(proc.pid, sig)  # the driver alone, not its process group
    _, err = proc.communicate(timeout=120)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143 and "terminated (SIGTERM)" in err and "Traceback" not in err, err
    deadline = time.monotonic() + 30
    while alive(workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = alive(workers)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"pool workers {sorted(left)} still running after their driver was stopped with {sig.name}"


# ------------------------------------------------------------------------------ run folder safety
TINY_DE = ["--suite", TINY, "--set", "run.methods=['de']", "--set", "run.folds=['S01']", "--set", "run.repeats=1"]

HOLD_LOCK = '''
import sys, time
from filelock import FileLock
lock = FileLock(sys.argv[1])  # kept referenced: a collected FileLock releases itself
lock.acquire()
print("held", flush=True)
time.sleep(600)
'''


def test_a_folder_in_use_is_refused_and_a_killed_holder_blocks_nothing(tmp_path):
    from fewshotgait.results.run_folder import LOCK

    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(out / LOCK)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        line = one_line_exit_2(fewshotgait("run", *TINY_DE, "--out", out))
        assert f"{out}: in use by another fewshotgait command" in line and "run another --out" in line
        line = one_line_exit_2(fewshotgait("tune-lr", "--method", "tl", "--suite", TINY, "--budget", "1", "--out", out))
        assert "in use by another fewshotgait command" in line and "tune-lr another --out" in line
        assert [p.name for p in out.iterdir()] == [LOCK]  # the refused commands wrote nothing
    finally:
        holder.kill()  # SIGKILL: the lock file stays behind, the lock itself dies with its holder
        holder.wait()
    assert (out / LOCK).exists()
    proc = fewshotgait("run", *TINY_DE, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert RunFolder(out).read_records()


EVIL = '''
import sys, torch


class Evil:
    def __reduce__(self):
        return (exec, (f"open({sys.argv[2]!r}, 'w').write('pwned')",))


torch.save({"format": "fewshotgait-artifact-1", "params": Evil()}, sys.argv[1])
'''


def test_a_malicious_artifact_is_refused_never_executed(tmp_path):
    out = tmp_path / "out"
    assert fewshotgait("run", *TINY_DE, "--out", out).returncode == 0
    (artifact,) = (out / "artifacts").glob("supervised-S01-*.pt")
    marker = tmp_path / "marker"
    subprocess.run([sys.executable, "-c", EVIL, str(artifact), str(marker)], check=True)
    (out / "records.jsonl").unlink()  # the cell runs again and looks its artifact up
    proc = fewshotgait("run", *TINY_DE, "--out", out)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("fewshotgait:")]  # after the progress lines
    assert f"{artifact}: refused" in line and "Unsupported global: GLOBAL exec" in line and "delete it" in line
    assert not marker.exists()
    # The file is live: a pickle-loading reader would have run it.
    subprocess.run([sys.executable, "-c", f"import torch; torch.load({str(artifact)!r}, weights_only=False)"],
                   capture_output=True)
    assert marker.read_text() == "pwned"


NOT_JSON = '''
import numpy as np
from fewshotgait.training import Method
from fewshotgait.training import finetune, random_init


class KeepsAnArray(Method):
    name = "keeps"
    description = "puts a numpy array in its artifact's info"
    default_lr = 1e-3
    pretraining = "keeps"
    settings_section = "keeps"
    settings_defaults = {}

    def pretrain(self, context):
        pretrained = random_init(context)
        pretrained.info["table"] = np.zeros(3)
        return pretrained

    def adapt(self, pretrained, calibration, steps, lr, seed, finetuning):
        return finetune(pretrained, calibration, steps, lr, bn="calibration")
'''


@pytest.mark.parametrize("executor", ["local", "processes"])
def test_an_artifact_that_is_not_tensors_and_json_fails_its_cells(tmp_path, executor):
    site = tmp_path / "site"
    site.mkdir()
    fake_distribution(site, "keeps", {"keeps": "keeps_plugin:KeepsAnArray"}, "keeps_plugin", NOT_JSON)
    out = tmp_path / "out"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['keeps','ri']", "--set", "run.folds=['S01']",
                       "--set", "run.repeats=1", "--executor", executor, "--workers", "1", "--out", out,
                       env_extra={"PYTHONPATH": str(site)})
    assert proc.returncode == 1, proc.stderr
    records = RunFolder(out).read_records()
    (failed,) = [r for r in records if r["method"] == "keeps"]
    assert failed["status"] == "failed" and "info must be JSON-serialisable" in failed["error"]
    assert {r["status"] for r in records if r["method"] == "ri"} == {"ok"}


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_every_output_file_follows_the_umask(tmp_path, umask):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "run", *map(str, TINY_DE), "--out", str(out)],
                          capture_output=True, text=True, preexec_fn=lambda: os.umask(umask))
    assert proc.returncode == 0, proc.stderr
    files = [p for p in out.rglob("*") if p.is_file()]
    names = {p.name for p in files}
    assert {"records.jsonl", "manifest.json", "summary.json", "table_s1.md", "fig_s1.png"} <= names
    assert any(p.suffix == ".pt" for p in files)
    assert {p.name: oct(p.stat().st_mode & 0o777) for p in files} == {p.name: oct(0o666 & ~umask) for p in files}
    dirs = [out, *(p for p in out.rglob("*") if p.is_dir())]
    assert {oct(p.stat().st_mode & 0o777) for p in dirs} == {oct(0o777 & ~umask)}


def blocked_signals(job) -> list[int]:
    """On a pool worker: the signals its main thread has blocked."""
    return sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, []))


@pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="POSIX signal masks")
def test_a_pool_worker_does_not_inherit_the_drivers_held_signals(tmp_path, harness_dataset):
    """The driver holds SIGINT and SIGTERM back while a submit spawns a worker, and a child inherits its
    parent's mask: a worker that kept it ignored the driver's terminate, and an interrupted IPOL run's
    driver then waited at exit for two workers that went on computing."""
    from test_harness import harness_for

    from fewshotgait.harness.executors import ProcessExecutor

    harness, _ = harness_for(tmp_path, harness_dataset, ["run.methods=['de']", "run.folds=['S02']"], "a")
    executor = ProcessExecutor(2)
    executor.start(harness)
    try:
        masks = [mask for _, mask in executor.map(blocked_signals, [0, 1], lambda item: ())]
    finally:
        executor.stop()
    assert masks and all(signal.SIGTERM not in m and signal.SIGINT not in m for m in masks), masks
