"""A complete fewshotgait method plugin: fine-tune only the three heads of the supervised model."""
from fewshotgait.method import Method
from fewshotgait.training import SUPERVISED_DEFAULTS, finetune, supervised_pretrain

HEADS = ("mode.", "phase.", "incline.")


class HeadsOnly(Method):
    name = "heads"
    description = "Supervised model, fine-tuning the three heads only"
    default_lr = 1e-3  # SGD fine-tuning lr; `fewshotgait tune-lr --method heads` searches `tunable`
    tunable = (1e-6, 1e-1)
    pretraining = "supervised"  # the same key and settings as DE/TL/SFT: their model is reused
    settings_section = "supervised"
    settings_defaults = SUPERVISED_DEFAULTS

    def pretrain(self, context):
        return supervised_pretrain(context)

    def adapt(self, pretrained, calibration, steps, lr, seed):
        heads = [name for name in pretrained.params if name.startswith(HEADS)]
        return finetune(pretrained, calibration, steps, lr, bn="running", trainable=heads)
