"""Everything a method is made of, in one package by role: the Method interface (`interface`), sampling
training windows (`batches`), supervised pre-training and random initialisation (`supervised`),
meta-training (`meta`: MAML, FOMAML, ANIL, Meta-SGD, MAML-LSLR), Reptile (`reptile`) and SGD
fine-tuning into Predictors (`finetune`).

Methods stay a few lines each by composing these, and a plugin may use them too: this package's
names are its public surface (`from fewshotgait.training import finetune_many, supervised_pretrain`),
and fewshotgait.method keeps offering the interface under its old name.
"""
from fewshotgait.training.batches import population_stats, support_ends, task_batch, windows_and_labels
from fewshotgait.training.finetune import (
    FINETUNE_PATHS,
    finetune,
    finetune_learned,
    finetune_many,
    finetune_reference,
    minibatch_plan,
    step_sizes_of,
    without_step_sizes,
)
from fewshotgait.training.interface import (
    BN_STATS,
    STEP_RULES,
    Calibration,
    FineTuning,
    Method,
    Predictor,
    PredictorSet,
    PretrainContext,
    Pretrained,
    adapt_sets,
    interface_problem,
    predict_many,
)
from fewshotgait.training.meta import (
    INNER_PARAMS,
    INNER_STEPS,
    MAML_DEFAULTS,
    OUTERS,
    QUERY_BNS,
    STEP_SIZES_AS,
    SUPPORTS,
    MetaSettings,
    head_names,
    inner_rule,
    meta_config,
    meta_pretrain,
    meta_train,
    refuse_minibatch_for_learned_steps,
    resolved_inner_step,
    settings_for_pretraining,
)
from fewshotgait.training.reptile import REPTILE_DEFAULTS, ReptileSettings, reptile_epsilon, reptile_pretrain, reptile_update
from fewshotgait.training.supervised import SUPERVISED_DEFAULTS, SupervisedSettings, random_init, supervised_pretrain

__all__ = [
    "Method", "PretrainContext", "Pretrained", "Calibration", "FineTuning", "Predictor", "PredictorSet",
    "STEP_RULES", "BN_STATS", "adapt_sets", "interface_problem", "predict_many",
    "windows_and_labels", "population_stats", "task_batch", "support_ends",
    "SupervisedSettings", "SUPERVISED_DEFAULTS", "supervised_pretrain", "random_init",
    "MetaSettings", "MAML_DEFAULTS", "OUTERS", "SUPPORTS", "QUERY_BNS", "INNER_STEPS", "INNER_PARAMS", "STEP_SIZES_AS",
    "inner_rule", "meta_config", "meta_pretrain", "meta_train", "head_names", "resolved_inner_step",
    "settings_for_pretraining", "refuse_minibatch_for_learned_steps",
    "ReptileSettings", "REPTILE_DEFAULTS", "reptile_pretrain", "reptile_epsilon", "reptile_update",
    "FINETUNE_PATHS", "finetune", "finetune_many", "finetune_reference", "minibatch_plan", "finetune_learned",
    "step_sizes_of", "without_step_sizes",
]
