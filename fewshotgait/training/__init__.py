"""Everything a method is made of (regrouped from fewshotgait.method, .training and .learners)."""
from fewshotgait.training.finetune import *  # noqa: F401,F403
from fewshotgait.training.interface import *  # noqa: F401,F403
from fewshotgait.training.meta import *  # noqa: F401,F403
