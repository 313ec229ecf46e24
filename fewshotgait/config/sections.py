"""The core sections of a configuration, each a frozen Settings dataclass (fewshotgait.settings): what
a suite's [suite], [data], [run], [grid], [report], [finetune], [tune] and [meta] tables hold, with
each default's source and checks. [model] and [loss] are fewshotgait.model's ModelSettings and
LossWeights; a method's own table is its Method.settings class plus its Adaptation (lr, bn_stats).

docs/PROTOCOL.md has every protocol choice with its reason; docs/STATISTICS.md the report settings.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from fewshotgait.data.simulator import SimulatorConfig
from fewshotgait.engine.device import DEVICES
from fewshotgait.engine.precision import PRECISIONS
from fewshotgait.errors import ConfigError
from fewshotgait.settings import Settings, setting
from fewshotgait.training import BN_STATS, STEP_RULES

PROTOCOLS = ("task", "subject")
CALIBRATION_WINDOWS = ("reach_back", "inside")
# report.aggregate, report.interval and report.confusion: fewshotgait/report/aggregation.py implements them
# (docs/STATISTICS.md: what each means and where each default comes from).
AGGREGATIONS = ("per_condition", "mode_mean", "pooled", "per_task")
INTERVAL_KINDS = ("bootstrap", "t", "paper")
CONFUSION_WEIGHTINGS = ("per_condition", "windows")
# tune.parameter: what tune-lr can search, in the order reproduce tunes them (alpha, beta, then the
# fine-tuning lr); tuning one uses the registered values of those before it.
TUNED_PARAMETERS = ("inner_lr", "meta_lr", "lr")
# tune.selection: "nested" (each outer fold's values chosen on inner folds of its own training subjects,
# used for that fold only) or "pooled" (one value for every fold, its objective averaged over the outer
# folds' inner folds, so a held-out subject's data help choose the value it is scored with).
SELECTIONS = ("nested", "pooled")
# tune.inner_folds: how each outer fold's inner folds are drawn (docs/TUNING.md, "Nested selection").
INNER_DESIGNS = ("paired", "drawn")
ALL_METHODS = ("maml", "fomaml", "ri", "de", "tl", "sft")  # run.methods' default: the paper's six


@dataclass(frozen=True)
class SuiteInfo(Settings):
    name: str = setting("", source="the suite file's name, else its stem (a label)", affects="none", doc="the suite file's stem unless it names itself")
    description: str = setting("", source='the suite file (a label)', affects="none")


@dataclass(frozen=True)
class DataSettings(Settings):
    # "simulator", a recordings directory (docs/RECORDINGS.md), or "memory:<name>" (the Python API).
    source: str = setting("simulator", source='argument (docs/SIMULATOR.md "The simulator: a stand-in for the paper\'s soft-sensor gait dataset"): the paper\'s recordings are private')
    window: int = setting(100, affects="pretraining", at_least=2,
                          source="the paper's k = 100 frames, about 1 s (Sec. III-A, Model input)")
    seed: int = setting(0, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): any fixed seed', doc="the simulator's seed")
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig, metadata={"affects": "records"})


@dataclass(frozen=True)
class RunSettings(Settings):
    methods: tuple[str, ...] = setting(ALL_METHODS, source="the paper's five methods (MAML, RI, DE, TL, SFT) and"
                                                           " first-order MAML")
    folds: str | tuple[str, ...] = setting("all", source="this package's reading: every subject held out once, each unseen subject against the other eight (Sec. IV-B)", doc='"all" or a list of held-out subjects')
    protocol: str = setting("task", choices=PROTOCOLS,
                            source="this package's reading (docs/PROTOCOL.md \"Decisions where the paper is silent\"): meta-testing adapts to 'an unseen"
                                   " task' (Sec. III-C), a task being one walking session (Sec. III-B)")
    repeats: int = setting(2, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): two calibration draws per point', at_least=1)
    seed: int = setting(0, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): any fixed seed')
    eval_stride: int = setting(1, source='argument (docs/PROTOCOL.md \"Decisions where the paper is silent\"): the paper scores every query window', at_least=1, doc="score every s-th evaluation window")
    min_evaluation_seconds: float = setting(1.0, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): one window\'s length of evaluation', doc="a trial must keep this much to evaluate on")
    calibration_offset: str = setting("random", source='argument (docs/PROTOCOL.md \"Decisions where the paper is silent\"): a seeded random place per trial and repeat, the same for every method', choices=("random", "start"),
                                      doc='"start": the first seconds of every trial')
    precision: str = setting("fp32", source='argument (docs/PERFORMANCE.md "bfloat16"): bf16 moved accuracies by up to 5.2 pp for x1.01 on the quick suite', affects="pretraining", choices=PRECISIONS,
                             doc="bf16: matrix products under autocast (fewshotgait/engine/precision.py)")
    # Which windows a calibration segment gives (docs/PROTOCOL.md): "reach_back" (one window per labelled
    # frame, the first reaching k-1 frames before the segment) or "inside" (only the windows wholly inside).
    calibration_windows: str = setting("reach_back", source='argument (docs/PROTOCOL.md "The fine-tuning protocol"): the stream before a labelled segment exists in deployment', choices=CALIBRATION_WINDOWS)
    # A fine-tune is recorded as diverged beyond these bounds (docs/STATISTICS.md, "Diverged points"):
    # an incline RMSE (deg) on the evaluation windows above diverged_rmse_deg, or a calibration loss above
    # diverged_loss_ratio x the loss at 0 steps. inf: no bound.
    diverged_rmse_deg: float = setting(90.0, source='argument (docs/STATISTICS.md "Diverged points"): beyond any physical incline error')
    diverged_loss_ratio: float = setting(10.0, source='argument (docs/STATISTICS.md "Diverged points")')
    # "auto" (CUDA when there is one, else the CPU), "cpu" or "cuda" (fewshotgait/engine/device.py);
    # resolved with the configuration, so the manifest names the device that ran.
    device: str = setting("auto", source='argument (docs/PROTOCOL.md "Further decisions"): the GPU a researcher has, else the CPU', affects="pretraining", choices=DEVICES)
    # torch's intra-op threads for every computation of the run, in the driver and in every worker of
    # every executor (harness.executors.compute_environment); "auto" keeps the process's count (torch's
    # default, or OMP_NUM_THREADS). The count changes the order of floating-point sums and so the low
    # bits of records: the same records on every executor need the same count, which this gives. 1 by
    # default: with --executor auto's one worker per core, the fastest layout measured on the paper suite.
    # affects "none": like the machine, it is recorded (manifest machine.torch_threads and this key),
    # not part of the run's identity, so a folder resumed with another count is not refused.
    threads: int | str = setting(1, affects="none",
                                 source='argument (docs/PERFORMANCE.md "Executors and threads"): with --executor auto, one one-thread'
                                        ' worker per core, the faster layout at the paper\'s scale; the same records on every executor',
                                 doc='"auto" (the process\'s own count) or a count >= 1')

    def check(self, where: str) -> None:
        for key in ("diverged_rmse_deg", "diverged_loss_ratio"):
            if not getattr(self, key) > 0:  # inf (no bound) passes; nan does not
                raise ConfigError(f"{where}.{key}: must be a number > 0 (inf: no bound), got {getattr(self, key)!r}")
        if not self.diverged_loss_ratio > 1:
            raise ConfigError(f"{where}.diverged_loss_ratio: must be > 1 (a ratio <= 1 calls every fine-tune that"
                              f" does not lower the calibration loss diverged), got {self.diverged_loss_ratio!r}")
        if self.threads != "auto" and (isinstance(self.threads, str) or self.threads < 1):
            raise ConfigError(f"{where}.threads: must be \"auto\" or a count >= 1, got {self.threads!r}")
        if not self.methods:
            raise ConfigError(f"{where}.methods: no method to run")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"{where}.methods: a method is listed twice: {list(self.methods)}")

    @property
    def held_out(self) -> list[str] | None:
        """The held-out subjects run.folds names, or None for every subject."""
        return None if self.folds == "all" else list(self.folds)


@dataclass(frozen=True)
class GridSettings(Settings):
    calibration_seconds: tuple[float, ...] = setting((3.5,), source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): the paper\'s S2 and S3 length, 3.5 s, alone; the paper\'s S1 grid is set by the suites that run S1')
    steps: tuple[int, ...] = setting((0, 1, 2, 3, 4), source="the paper's fine-tuning steps 0 to 4 (Sec. IV-D, Evaluation scenarios)")

    def check(self, where: str) -> None:
        if not self.steps or any(s < 0 for s in self.steps):
            raise ConfigError(f"{where}.steps: need one or more step counts >= 0, got {list(self.steps)}")
        if not self.calibration_seconds or any(c <= 0 for c in self.calibration_seconds):
            raise ConfigError(f"{where}.calibration_seconds: need one or more lengths > 0,"
                              f" got {list(self.calibration_seconds)}")

    @property
    def scored_steps(self) -> list[int]:
        """The step counts an adaptation is scored at: the grid's and 0, the divergence baseline."""
        return sorted({0, *self.steps})


@dataclass(frozen=True)
class ReportSettings(Settings):
    s1_steps: int = setting(4, affects="report", source="the paper's S1: four fine-tuning steps (Sec. IV-D)")
    s2_calibration_seconds: float = setting(3.5, affects="report", source="the paper's S2: 3.5 s (Sec. IV-D)")
    s3_calibration_seconds: float = setting(3.5, affects="report", source="the paper's S3: 3.5 s (Sec. IV-D)")
    s3_steps: int = setting(4, affects="report", source="the paper's S3: four steps (Sec. IV-D)")
    confusion_steps: int = setting(2, affects="report", source="the paper's confusion matrices: two steps (Sec. IV-E3)")
    # Within a subject (fewshotgait/report/aggregation.py, docs/STATISTICS.md): "per_condition" (pooled within
    # each condition unit, then the mean over units: the weights that reproduce the paper's Table I
    # accuracy Averages from its Table II), "mode_mean", "pooled" or "per_task".
    aggregate: str = setting("per_condition", affects="report", choices=AGGREGATIONS,
                             source="argument (docs/STATISTICS.md \"How a subject's value is formed (`report.aggregate`)\"): the weights that reproduce the paper's Table I"
                                    " Averages from its Table II")
    # Across subjects: "bootstrap" (95% percentile, inside the values' range), "t" (Student-t), or
    # "paper" (the paper's t-interval over the pooled subject x unit values).
    interval: str = setting("bootstrap", source='argument (docs/STATISTICS.md "Intervals (`report.interval`)"): intervals across subjects that stay in [0, 1]', affects="report", choices=INTERVAL_KINDS)
    # Gait-phase confusion: "per_condition" (normalised within each condition unit, then averaged as the
    # averages weigh) or "windows" (counts summed).
    confusion: str = setting("per_condition", source='argument (docs/STATISTICS.md "Confusion matrices (`report.confusion`)"): weighted as the averages are', affects="report", choices=CONFUSION_WEIGHTINGS)


@dataclass(frozen=True)
class FineTuneSettings(Settings):
    # What one fine-tuning step is (fewshotgait.training.FineTuning; the paper does not say): "mean" one
    # full-batch SGD update on the mean loss, "sum" on the summed loss, "minibatch" one epoch of
    # mini-batch SGD with `batch_size` windows per batch. "sum" is the only reading under which the
    # paper's stated RI and SFT lrs move the model at all (docs/results/2026-12-18-step-rule-study.md).
    step: str = setting("sum", choices=STEP_RULES,
                        source="the step-rule study's criterion, written before it ran, applied to inner-fold validation"
                               " subjects only at the study's scale, alpha and beta tuned per reading, nested"
                               " (docs/results/2026-12-24-nested-reproduce.md; first scored on held-out subjects,"
                               " docs/results/2026-12-18-step-rule-study.md, with the same choice)")
    # The paper states a batch of 200 for the baselines' Adam pre-training only; that it is also the
    # fine-tuning mini-batch (finetune.step = "minibatch") is this package's reading.
    batch_size: int = setting(200, at_least=1, source="this package's reading: the paper's 200 is the baselines'"
                                                     " Adam pre-training batch (Sec. IV-C)")


@dataclass(frozen=True)
class TuneSettings(Settings):
    """`fewshotgait tune-lr` (docs/TUNING.md; the code: fewshotgait/tuning/)."""

    budget: int = setting(12, source='assumption (docs/TUNING.md "Tuning learning rates"): probes per method', affects="none", at_least=1,
                          doc="probes in all: the first `initial_points` random, the rest guided")
    initial_points: int = setting(3, source='assumption (docs/TUNING.md "Tuning learning rates")', affects="tuning", at_least=1)
    xi: float = setting(0.01, source='assumption (docs/TUNING.md "Tuning learning rates"): a small exploration margin', affects="tuning", at_least=0, doc="expected-improvement exploration margin")
    incline_weight: float = setting(0.0, source='assumption (docs/TUNING.md "Tuning learning rates"): accuracy alone is maximised', affects="tuning", at_least=0,
                                    doc="objective -= weight * incline RMSE (deg, capped at 90)")
    outer_folds: int = setting(0, source='assumption (docs/TUNING.md "Tuning learning rates"): every outer fold of run.folds takes part', affects="tuning", at_least=0, doc="0: every fold of run.folds; N: the first N")
    # The inner-fold design (docs/TUNING.md, "Nested selection"): per outer fold, this many validation
    # subjects drawn (seeded) from its training subjects, each one inner fold pre-trained on the rest.
    validation_subjects: int = setting(1, affects="tuning", at_least=1,
                                       source="this package's choice, for cost: one inner pre-training per outer"
                                              " fold and pre-training key (docs/TUNING.md \"The inner-fold design and its cost\")")
    # Enters no identity: a nested and a pooled search log their probes in files of their own, and a run
    # records each fold's values and their source.
    # "paired" (with validation_subjects = 1): the outer folds are paired (seeded); in a pair (A, B), B is
    # A's validation subject and A is B's, both pre-trained on the same other subjects, so one inner
    # pre-training serves two outer folds (an odd one out draws its own). "drawn": each outer fold draws
    # its validation subjects on its own, one inner pre-training per outer fold.
    inner_folds: str = setting("paired", affects="tuning", choices=INNER_DESIGNS,
                               source="this package's choice, for cost: half the inner pre-trainings of"
                                      " 'drawn', neither ever sees the outer held-out subject (docs/TUNING.md"
                                      " \"The inner-fold design and its cost\")")
    selection: str = setting("nested", affects="none", choices=SELECTIONS,
                             source="argument (docs/TUNING.md \"Nested selection\"): a value is never used on a"
                                    " subject whose data helped choose it")
    repeats: int = setting(1, source='assumption (docs/TUNING.md "Tuning learning rates"): one calibration draw per probe', affects="tuning", at_least=1)
    use_tuned: bool = setting(True, source="argument (docs/TUNING.md \"Tuning learning rates\"): after the paper's text, a value chosen on inner folds is the"
                                       " protocol's source", affects="none", doc="`run` uses a matching registered tuned value")
    # What tune-lr searches: "lr" (the fine-tuning lr), "inner_lr" (alpha) or "meta_lr" (beta).
    parameter: str = setting("lr", source='assumption (docs/TUNING.md "Tuning learning rates"): the fine-tuning lr; the paper picks each method\'s by Bayesian optimisation', affects="tuning", choices=TUNED_PARAMETERS)
    meta_epochs: int = setting(0, source='assumption (docs/TUNING.md "Tuning learning rates"): the method\'s own budget', affects="tuning", at_least=0,
                               doc="> 0: meta-epochs inside tuning for inner_lr / meta_lr (cheaper probes)")
    # What `reproduce` tunes on inner folds, run in the order alpha, beta, lr (docs/REPRODUCING.md).
    reproduce: tuple[str, ...] = setting(TUNED_PARAMETERS, source='argument (docs/PROTOCOL.md \"Decisions where the paper is silent\"): the paper tunes alpha, beta and the fine-tuning lr and reports neither alpha nor beta; here each is tuned on inner folds, alpha first', affects="tuning")

    def check(self, where: str) -> None:
        unknown = [p for p in self.reproduce if p not in TUNED_PARAMETERS]
        if unknown or len(set(self.reproduce)) != len(self.reproduce):
            raise ConfigError(f"{where}.reproduce: a list of distinct parameters among {', '.join(TUNED_PARAMETERS)},"
                              f" got {list(self.reproduce)!r}")


@dataclass(frozen=True)
class MetaBudget(Settings):
    """[meta]: budgets every meta-learner inherits unless its own table sets the key (unset: each
    method's own default). They enter no identity: what counts is each method's resolved value."""

    meta_epochs: int | None = setting(None, affects="none", at_least=0)
    meta_batch: int | None = setting(None, affects="none", at_least=1)
    inner_steps: int | None = setting(None, affects="none", at_least=1)
    bn_stat_windows: int | None = setting(None, affects="none", at_least=1)


@dataclass(frozen=True)
class Adaptation(Settings):
    """A method's own adaptation keys in its table: the fine-tuning lr and the BatchNorm statistics."""

    # A number, or the name of the settings key it follows (MAML: "inner_lr"); None: never fine-tunes.
    lr: float | str | None = setting(None)
    bn_stats: str = setting("running", choices=BN_STATS)

    def to_dict(self) -> dict:
        return {"lr": self.lr, "bn_stats": self.bn_stats} if self.lr is not None else {"bn_stats": self.bn_stats}

