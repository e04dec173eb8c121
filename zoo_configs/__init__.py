"""rl_zoo3 hyperparameter files, one ``<algo>.yml`` per algorithm name, shipped as package data."""
