"""The Method interface: what every adaptation method, built-in or plugin, provides.

A method has two stages, as in the paper:

    pretrained = method.pretrain(context)                       # once per fold, on training subjects
    predictors = method.adapt(pretrained, calibration, steps, lr, seed)   # per calibration set

`adapt` returns one Predictor per step count 0..steps, all from ONE adaptation run, so a 0-4
step sweep costs one 4-step run. It must not change `pretrained` (work on copies: the engine's
functions never write to their inputs).

Methods whose `pretraining` key and settings agree share one pre-training artifact per fold
(DE, TL and SFT share the supervised model); the harness computes it once and caches it by a
hash of its inputs. Settings live in the suite's block named by `settings_section`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from . import fused, model
from .model import Buffers, BNStats, Labels, ModelConfig, Outputs, Params
from .precision import full
from .windows import Task, WindowedData


@dataclass
class PretrainContext:
    """Everything pre-training may look at: the training subjects of one fold, nothing else."""

    data: WindowedData
    tasks: list[Task]  # the training subjects' trials
    model: ModelConfig
    buffers: Buffers  # input normalisation from the training subjects; BN statistics unset
    settings: dict  # the method's resolved settings block
    seed: int
    progress: Callable[[str, int, int], None] = lambda label, done, total: None

    def generator(self) -> torch.Generator:
        return torch.Generator().manual_seed(self.seed)

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed)


@dataclass
class Pretrained:
    """A pre-training artifact: parameters, buffers and a free-form log (losses, epochs run)."""

    params: Params
    buffers: Buffers
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Calibration:
    """The new subject's calibration windows and their labels."""

    x: Tensor  # (N, C, k)
    y: Labels


@dataclass
class Predictor:
    """A fixed set of parameters plus the BatchNorm statistics used at deployment."""

    params: Params
    buffers: Buffers
    bn_stats: BNStats = "running"

    @property
    def foldable(self) -> bool:
        """True when fewshotgait.fused computes it (the DCNN with fixed BatchNorm statistics)."""
        return not (isinstance(self.bn_stats, str) and self.bn_stats != "running") and fused.supports(self.params)

    @torch.no_grad()
    def __call__(self, x: Tensor, chunk: int = 8192) -> Outputs:
        if self.foldable:
            return fused.predict_many([(self.params, self.buffers, self.bn_stats)], x, chunk)[0]
        return self.reference(x, chunk)

    @torch.no_grad()
    def reference(self, x: Tensor, chunk: int = 8192) -> Outputs:
        """model.forward, a chunk at a time (what __call__ equals to float precision)."""
        parts = [model.forward(self.params, self.buffers, x[i:i + chunk], self.bn_stats)
                 for i in range(0, len(x), chunk)]
        return Outputs(*(torch.cat(p) for p in zip(*parts)))


@torch.no_grad()
def predict_many(predictors, x: Tensor, chunk: int = 8192) -> list[Outputs]:
    """Each predictor's outputs on the same windows x, e.g. every step count of one adaptation.

    Built-in Predictors of the DCNN share one pass (fused.predict_many: x is normalised once and
    their first layers are one GEMM); a repeated predictor is computed once; anything else (a
    plugin's own predictor class) is called as it is.
    """
    unique = {id(p): p for p in predictors}
    fast = [p for p in unique.values() if type(p) is Predictor and p.foldable]
    results = {}
    if fast:
        outputs = fused.predict_many([(p.params, p.buffers, p.bn_stats) for p in fast], x, chunk)
        results = {id(p): o for p, o in zip(fast, outputs)}
    for key, p in unique.items():
        if key not in results:
            results[key] = p(x)
    # float32 for the metrics whatever precision computed them (run.precision = "bf16").
    return [Outputs(*(full(t) for t in results[id(p)])) for p in predictors]


class Method:
    """Base class with the interface's defaults; subclass it (or provide the same attributes)."""

    name: str = ""
    description: str = ""
    #: Default SGD fine-tuning learning rate; None for a method that never fine-tunes.
    default_lr: float | None = None
    #: Range that `fewshotgait tune-lr` searches (log-uniform).
    tunable: tuple[float, float] = (1e-7, 1e-1)
    #: Key of the shared pre-training artifact (methods with equal keys and settings share it).
    pretraining: str = ""
    #: The settings block this method reads, and its defaults.
    settings_section: str = ""
    settings_defaults: dict = {}

    @property
    def fine_tunes(self) -> bool:
        return self.default_lr is not None

    def pretrain(self, context: PretrainContext) -> Pretrained:
        raise NotImplementedError

    def adapt(self, pretrained: Pretrained, calibration: Calibration, steps: int, lr: float,
              seed: int) -> list[Predictor]:
        raise NotImplementedError

    def adapt_many(self, pretrained: Pretrained, calibrations: list[Calibration], steps: int, lr: float,
                   seed: int) -> list[list[Predictor]]:
        """Adapt to many calibration sets; override to batch them."""
        return [self.adapt(pretrained, c, steps, lr, seed + i) for i, c in enumerate(calibrations)]


REQUIRED_ATTRIBUTES = ("name", "description", "pretraining", "settings_section", "settings_defaults",
                       "default_lr", "tunable")
REQUIRED_METHODS = ("pretrain", "adapt", "adapt_many")


def interface_problem(obj) -> str | None:
    """Why `obj` is not a usable method, or None if it is."""
    for attribute in REQUIRED_ATTRIBUTES:
        if not hasattr(obj, attribute):
            return f"missing attribute {attribute!r}"
    for name in REQUIRED_METHODS:
        if not callable(getattr(obj, name, None)):
            return f"missing method {name}()"
    lo, hi = obj.tunable
    if not (0 < lo < hi):
        return f"tunable range {obj.tunable!r} is not 0 < low < high"
    if not isinstance(obj.settings_defaults, dict):
        return "settings_defaults is not a dict"
    return None
