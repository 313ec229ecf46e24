"""MAML with learned per-step, per-layer step sizes ("LSLR", Antoniou et al., ICLR 2019): N inner
steps, one learned step size per parameter tensor and step; fine-tuning step k at step k's sizes."""
from fewshotgait.training import LSLR_DEFAULTS

from .metasgd import MetaSGD


class MAMLLSLR(MetaSGD):
    name = "maml_lslr"
    description = "MAML, N inner steps with learned per-step, per-layer step sizes (LSLR), fine-tuned at them"
    source = "Antoniou, Edwards, Storkey: How to train your MAML, ICLR 2019 (arXiv:1810.09502), LSLR only"
    pretraining = "maml_lslr"
    settings_section = "maml_lslr"
    settings_defaults = LSLR_DEFAULTS
    step_sizes = "layer"
