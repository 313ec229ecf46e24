"""The results layer, below the harness that writes results and the reports that read them: the
record schema (`records`), the per-point metrics and their registry (`metrics`), when a fine-tune
counts as diverged (`divergence`), and the run folder on disk (`run_folder`)."""
