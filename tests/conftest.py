"""Test-wide settings: the JAX path runs in float64 so it can be held to the reference at 1e-9."""

import jax

jax.config.update("jax_enable_x64", True)
