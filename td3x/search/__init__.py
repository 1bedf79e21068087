"""Hyperparameter search: spaces, the genetic algorithm, vmapped populations, sweeps."""
