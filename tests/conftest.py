"""Strict JAX for the whole suite: float64 available (tests choose their dtype explicitly)
and implicit rank promotion is an error, as in diffrax/equinox's test config."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
