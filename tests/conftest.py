"""Suite-wide JAX flags: float64 and strict rank promotion (tests on float32 say so explicitly)."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
