"""Suite files: the declarative TOML files of suites/ (or any .toml path), and `--set KEY=VALUE`."""
from __future__ import annotations

from pathlib import Path

from fewshotgait.errors import ConfigError
from fewshotgait.util.toml import tomllib


def _suites_dir() -> Path:
    try:  # installed (wheel or editable): the package fewshotgait_suites is the folder suites/
        import fewshotgait_suites

        return Path(fewshotgait_suites.__file__).resolve().parent
    except ImportError:  # a source checkout on sys.path without an install
        return Path(__file__).resolve().parents[2] / "suites"


SUITES_DIR = _suites_dir()


def list_suites(directory: Path = SUITES_DIR) -> dict[str, Path]:
    return {p.stem: p for p in sorted(directory.glob("*.toml"))}


def suite_descriptions(directory: Path = SUITES_DIR) -> dict[str, tuple[str, str | None]]:
    """Per declared suite: (its suite.description, None), or ("", the TOML error) for a broken file."""
    out = {}
    for name, path in list_suites(directory).items():
        try:
            suite = tomllib.loads(path.read_text()).get("suite", {})
            out[name] = (suite.get("description", "") if isinstance(suite, dict) else "", None)
        except tomllib.TOMLDecodeError as exc:
            out[name] = ("", str(exc))
    return out


def read_suite(name_or_path: str, directory: Path = SUITES_DIR) -> tuple[dict, Path]:
    path = Path(name_or_path)
    if not (path.suffix == ".toml" and path.is_file()):
        suites = list_suites(directory)
        if name_or_path not in suites:
            raise ConfigError(f"unknown suite {name_or_path!r} (available: {', '.join(suites)}; or a path to a .toml file)")
        path = suites[name_or_path]
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")), path
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def parse_assignment(text: str) -> tuple[list[str], object]:
    """'maml.meta_epochs=50' -> (['maml', 'meta_epochs'], 50); values are TOML, bare words are strings."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. maml.meta_epochs=50")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw[:1] in "[{" and raw:
            # What a shell leaves of an unquoted list ([S01,S02] for ['S01','S02']): never a string.
            raise ConfigError(f"--set {text!r}: {raw!r} starts like a TOML list or table but is not valid"
                              " TOML; quote strings inside it and the whole argument,"
                              f" e.g. --set \"{key.strip()}=['S01','S02']\"") from None
        value = raw
    return key.strip().split("."), value


def nest(path: list[str], value) -> dict:
    layer: dict = value
    for part in reversed(path):
        layer = {part: layer}
    return layer
