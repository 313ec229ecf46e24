"""A complete fewshotgait method plugin: fine-tune only the three heads of the supervised model."""
from fewshotgait.training import Method, SupervisedSettings, finetune_many, supervised_pretrain

HEADS = ("mode.", "phase.", "incline.")


class HeadsOnly(Method):
    name = "heads"
    description = "Supervised model, fine-tuning the three heads only"
    default_lr = 1e-3  # SGD fine-tuning lr; `fewshotgait tune-lr --method heads` searches `tunable`
    tunable = (1e-6, 1e-1)
    pretraining = "supervised"  # the same key and settings as DE/TL/SFT: their model is reused
    settings_section = "supervised"
    settings = SupervisedSettings  # the section's typed settings: defaults, sources and checks
    default_bn_stats = "running"  # heads.bn_stats in a suite switches it

    def pretrain(self, context):
        return supervised_pretrain(context)  # reads context.settings (a SupervisedSettings) and [loss]

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        # `finetuning` carries the suite's step definition, BatchNorm statistics and loss weights.
        heads = [name for name in pretrained.params if name.startswith(HEADS)]
        return finetune_many(pretrained, calibrations, steps, lr, finetuning, trainable=heads)
