"""RI: no pre-training; the calibration set is all the model ever sees."""
from fewshotgait.method import Method
from fewshotgait.training import finetune, finetune_many, random_init


class RandomInit(Method):
    name = "ri"
    description = "Random initialisation, trained from scratch on the calibration data"
    default_lr = 1.5e-4
    pretraining = "ri"
    settings_section = "ri"
    settings_defaults = {}

    def pretrain(self, context):
        return random_init(context)

    def adapt(self, pretrained, calibration, steps, lr, seed):
        # No pre-training statistics exist: BatchNorm uses the calibration set's.
        return finetune(pretrained, calibration, steps, lr, bn="calibration")

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        return finetune_many(pretrained, calibrations, steps, lr, bn="calibration")  # all sets at once
