"""MAML (the paper's method): second-order meta-training, then SGD on the calibration set."""
from fewshotgait.training import Method
from fewshotgait.training import MAML_DEFAULTS, finetune_many, meta_pretrain


class MAML(Method):
    name = "maml"
    description = "Model-agnostic meta-learning (second order), then SGD fine-tuning"
    # The paper's fine-tuning lr for MAML (Sec. IV, chosen by Bayesian optimisation apart from alpha).
    # `maml.lr = "inner_lr"` fine-tunes at alpha instead, the step size it was meta-trained for.
    source = "Finn, Abbeel, Levine: Model-agnostic meta-learning for fast adaptation of deep networks, ICML 2017"
    default_lr = 3e-4
    lr_follows = "inner_lr"
    pretraining = "maml"
    settings_section = "maml"
    settings_defaults = MAML_DEFAULTS
    # The calibration set's BatchNorm statistics: what the inner step saw in meta-training.
    default_bn_stats = "calibration"
    first_order = False

    def pretrain(self, context):
        return meta_pretrain(context, first_order=self.first_order)

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        return finetune_many(pretrained, calibrations, steps, lr, finetuning)  # all sets at once
