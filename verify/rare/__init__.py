"""Rare failures: stop when the verdict is decided, search for counterexamples,
estimate small probabilities."""
