"""Tables, statistics, figures, the paper's results and claims, and comparisons, built from records."""
