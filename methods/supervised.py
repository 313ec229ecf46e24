"""DE, TL and SFT: one supervised pre-trained model (shared), three ways to adapt it."""
from fewshotgait.method import Method
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN
from fewshotgait.training import SUPERVISED_DEFAULTS, finetune, finetune_many, supervised_pretrain


class Supervised(Method):
    """Supervised pre-training on the training subjects (Adam, batch 200, to a validation plateau)."""

    pretraining = "supervised"
    settings_section = "supervised"
    settings_defaults = SUPERVISED_DEFAULTS

    def pretrain(self, context):
        return supervised_pretrain(context)


class DirectEvaluation(Supervised):
    name = "de"
    description = "Direct evaluation of the supervised model (no fine-tuning)"
    default_lr = None  # never fine-tunes

    def adapt(self, pretrained, calibration, steps, lr, seed):
        return finetune(pretrained, calibration, 0, 0.0) * (steps + 1)

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        only = finetune(pretrained, calibrations[0], 0, 0.0)[0] if calibrations else None
        return [[only] * (steps + 1) for _ in calibrations]  # the same model for every set


class TransferLearning(Supervised):
    name = "tl"
    description = "Supervised model fine-tuned with the convolution and BatchNorm frozen"
    default_lr = 8e-4

    def adapt(self, pretrained, calibration, steps, lr, seed):
        return self.adapt_many(pretrained, [calibration], steps, lr, seed)[0]

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        trainable = [k for k in pretrained.params if k not in FEATURE_EXTRACTOR_FROZEN]
        return finetune_many(pretrained, calibrations, steps, lr, bn="running", trainable=trainable)


class StandardFineTuning(Supervised):
    name = "sft"
    description = "Supervised model fine-tuned on all layers"
    default_lr = 1e-6

    def adapt(self, pretrained, calibration, steps, lr, seed):
        return finetune(pretrained, calibration, steps, lr, bn="running")

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        return finetune_many(pretrained, calibrations, steps, lr, bn="running")  # all sets at once
