"""What a wheel install gets: the core, the built-in methods and the suite files."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_ships_methods_suites_and_reference_data(tmp_path):
    # Without build isolation when setuptools is here (seconds, offline); with it otherwise.
    isolation = ["--no-build-isolation"] if importlib.util.find_spec("setuptools") else []
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", *isolation, "-w", str(tmp_path),
                           str(ROOT)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("fewshotgait-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    suites = {p.name for p in (ROOT / "suites").glob("*.toml")}
    assert suites >= {"quick.toml", "S1.toml", "S2.toml", "S3.toml", "paper.toml"}
    assert {f"fewshotgait_suites/{s}" for s in suites} <= names
    assert {f"fewshotgait_methods/{p.name}" for p in (ROOT / "methods").glob("*.py")} <= names
    assert {"fewshotgait/reference/kinematics.json", "fewshotgait/reference/paper_results.json"} <= names
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[fewshotgait.methods]" in text and "maml = fewshotgait_methods.maml:MAML" in text


def test_suites_are_found_where_the_package_is_installed():
    import fewshotgait_suites

    from fewshotgait.config import SUITES_DIR, list_suites

    assert SUITES_DIR == Path(fewshotgait_suites.__file__).resolve().parent
    assert SUITES_DIR.resolve() == (ROOT / "suites").resolve()  # editable install: the checkout's folder
    assert {"quick", "S1", "S2", "S3", "paper"} <= set(list_suites())
