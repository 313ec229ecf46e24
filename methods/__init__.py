"""The built-in methods (installed as the package fewshotgait_methods).

They are registered in pyproject.toml under the entry-point group "fewshotgait.methods", the
same way a third-party plugin registers its own; nothing in the core imports them directly.
"""
