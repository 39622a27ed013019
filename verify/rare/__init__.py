"""Rare failures: stopping when decided, searching for counterexamples, estimating small probabilities."""
