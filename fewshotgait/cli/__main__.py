"""`python -m fewshotgait.cli`: the same command line as `fewshotgait`."""
from fewshotgait.cli import main

main()
