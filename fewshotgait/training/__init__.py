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
    ANIL_DEFAULTS,
    FOMAML_DEFAULTS,
    INNER_PARAMS,
    INNER_STEPS,
    LSLR_DEFAULTS,
    MAML_DEFAULTS,
    METASGD_DEFAULTS,
    OUTERS,
    QUERY_BNS,
    STEP_SIZES_AS,
    SUPPORTS,
    head_names,
    inner_rule,
    meta_config,
    meta_pretrain,
    meta_train,
)
from fewshotgait.training.reptile import REPTILE_DEFAULTS, reptile_epsilon, reptile_pretrain, reptile_update
from fewshotgait.training.supervised import SUPERVISED_DEFAULTS, random_init, supervised_pretrain

__all__ = [
    "Method", "PretrainContext", "Pretrained", "Calibration", "FineTuning", "Predictor", "PredictorSet",
    "STEP_RULES", "BN_STATS", "adapt_sets", "interface_problem", "predict_many",
    "windows_and_labels", "population_stats", "task_batch", "support_ends",
    "SUPERVISED_DEFAULTS", "supervised_pretrain", "random_init",
    "MAML_DEFAULTS", "FOMAML_DEFAULTS", "ANIL_DEFAULTS", "METASGD_DEFAULTS", "LSLR_DEFAULTS", "OUTERS", "SUPPORTS",
    "QUERY_BNS", "INNER_STEPS", "INNER_PARAMS", "STEP_SIZES_AS", "inner_rule", "meta_config", "meta_pretrain",
    "meta_train", "head_names",
    "REPTILE_DEFAULTS", "reptile_pretrain", "reptile_epsilon", "reptile_update",
    "FINETUNE_PATHS", "finetune", "finetune_many", "finetune_reference", "minibatch_plan", "finetune_learned",
    "step_sizes_of", "without_step_sizes",
]
