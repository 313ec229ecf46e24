"""The Method interface under its first name: plugins written as `from fewshotgait.method import Method`
keep working. It lives in fewshotgait.training.interface, beside the procedures methods are made of."""
from fewshotgait.training.interface import (  # noqa: F401
    ADAPT_SIGNATURES,
    BN_STATS,
    REQUIRED_ATTRIBUTES,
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
    signature_problem,
)

__all__ = ["Method", "PretrainContext", "Pretrained", "Calibration", "FineTuning", "Predictor", "PredictorSet",
           "STEP_RULES", "BN_STATS", "adapt_sets", "interface_problem", "signature_problem", "predict_many",
           "ADAPT_SIGNATURES", "REQUIRED_ATTRIBUTES"]
