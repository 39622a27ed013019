"""Physics and the on-board controller: pure JAX functions over pytrees.

Imports nothing of ours outside `model/`. Angles are radians, math convention (see `model.angles`).
"""
