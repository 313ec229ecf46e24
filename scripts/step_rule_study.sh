#!/usr/bin/env bash
# The step-rule study, one reading: bash scripts/step_rule_study.sh READING  (the same scale for every reading)
set -euo pipefail
R=$1
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=${THREADS:-1} MKL_NUM_THREADS=${THREADS:-1}
# --executor local: one reading per core, several readings side by side (the study was run so).
/usr/bin/time -v .venv/bin/fewshotgait reproduce --suite paper --out results/study/$R --executor local \
  --set finetune.step=$R \
  --set data.simulator.treadmill_trials_per_condition=1 --set data.simulator.treadmill_seconds=60.0 \
  --set "run.folds=['S01','S05','S09']" --set run.repeats=1 \
  --set maml.meta_epochs=20 --set fomaml.meta_epochs=20 \
  --set supervised.samples_per_epoch=20000 --set supervised.max_epochs=15 \
  --set "tune.reproduce=['inner_lr','meta_lr']" --set tune.budget=4 --set tune.meta_epochs=8 \
  --set tune.outer_folds=1 --format markdown
