"""MAML (the paper's method): second-order meta-training, then SGD on the calibration set."""
from fewshotgait.method import Method
from fewshotgait.training import MAML_DEFAULTS, finetune, finetune_many, meta_pretrain


class MAML(Method):
    name = "maml"
    description = "Model-agnostic meta-learning (second order), then SGD fine-tuning"
    default_lr = 3e-4  # the paper's tuned value
    pretraining = "maml"
    settings_section = "maml"
    settings_defaults = MAML_DEFAULTS
    first_order = False

    def pretrain(self, context):
        return meta_pretrain(context, first_order=self.first_order)

    def adapt(self, pretrained, calibration, steps, lr, seed):
        # BatchNorm uses the calibration set's statistics, as the inner step did in meta-training.
        return finetune(pretrained, calibration, steps, lr, bn="calibration")

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        return finetune_many(pretrained, calibrations, steps, lr, bn="calibration")  # all sets at once
