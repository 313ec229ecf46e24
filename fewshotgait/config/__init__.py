"""The typed configuration: the sections a suite may set (`sections`, and each method's own class),
the frozen tree every layer below the command line takes (`tree.Config`), the resolver of suite
files and --set overrides (`resolve`), the identities derived from it (`identity`), and the
upgrade of what older versions wrote (`upgrade`)."""
from fewshotgait.config.identity import identity
from fewshotgait.config.resolve import defaults, resolve, resolve_run, validate
from fewshotgait.config.sections import (
    AGGREGATIONS,
    ALL_METHODS,
    CALIBRATION_WINDOWS,
    CONFUSION_WEIGHTINGS,
    INTERVAL_KINDS,
    PROTOCOLS,
    TUNED_PARAMETERS,
)
from fewshotgait.config.suites import SUITES_DIR, list_suites, nest, parse_assignment, read_suite, suite_descriptions
from fewshotgait.config.stored import from_dict
from fewshotgait.config.tree import Config
from fewshotgait.config.upgrade import SCHEMA_VERSION, upgrade
from fewshotgait.util.hashing import stable_hash

__all__ = ["Config", "from_dict", "resolve", "resolve_run", "validate", "defaults", "identity", "stable_hash",
           "upgrade", "SCHEMA_VERSION", "read_suite", "list_suites", "suite_descriptions", "parse_assignment", "nest",
           "SUITES_DIR", "AGGREGATIONS", "INTERVAL_KINDS", "CONFUSION_WEIGHTINGS", "PROTOCOLS", "CALIBRATION_WINDOWS",
           "TUNED_PARAMETERS", "ALL_METHODS"]
