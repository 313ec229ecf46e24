"""Meta-SGD (Li et al., 2017): a parameter-shaped step size alpha meta-learned with theta (one inner
step, theta' = theta - alpha o grad); fine-tuning at the learned alpha times `metasgd.lr`."""
from fewshotgait.training import METASGD_DEFAULTS, finetune_learned, meta_train
from fewshotgait.training import Method


class MetaSGD(Method):
    name = "metasgd"
    description = "Meta-SGD: MAML with a learned per-parameter step size, fine-tuned at the learned steps"
    source = "Li, Zhou, Chen, Li: Meta-SGD: Learning to learn quickly for few-shot learning, 2017 (arXiv:1707.09835)"
    # `lr` is a scale of the learned step sizes: 1 adapts at alpha exactly, as the paper does at test
    # time. tune-lr searches it over two decades either side; inner_lr (alpha_0) and meta_lr over the
    # MAML range.
    default_lr = 1.0
    lr_reading = "x learned step sizes"
    lr_source = "1 x the learned step sizes, as the paper adapts, docs/METHODS.md"
    tunable = (1e-2, 1e2)
    tunable_ranges = {"inner_lr": (1e-7, 1e-1), "meta_lr": (1e-7, 1e-1)}
    pretraining = "metasgd"
    settings_section = "metasgd"
    settings_defaults = METASGD_DEFAULTS
    default_bn_stats = "calibration"  # as MAML: the statistics the inner step saw in meta-training
    # Meta-training's inner step is full-batch: with finetune.step = "minibatch" set inner_step to
    # "mean" or "sum" (refused otherwise); fine-tuning honours every step rule.
    ignores = {"inner_step = minibatch": "learned step sizes are meta-trained on full-batch inner steps (refused)"}
    step_sizes = "parameter"

    def pretrain(self, context):
        return meta_train(context, step_sizes=self.step_sizes)

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        return finetune_learned(pretrained, calibrations, steps, lr, finetuning)
