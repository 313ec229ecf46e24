"""The built-in suite files (*.toml), installed as the package `fewshotgait_suites` so that a
wheel install finds them as an editable one does (fewshotgait.config.SUITES_DIR)."""
