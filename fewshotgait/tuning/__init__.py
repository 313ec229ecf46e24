"""Learning-rate selection by Bayesian optimisation on inner folds."""
