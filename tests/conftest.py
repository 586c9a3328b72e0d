"""Test-wide settings: the JAX path runs in float64 so it can be held to the reference at 1e-9,
and the CLI's persistent compilation cache stays off (tests leave nothing in the user's home)."""

import os

import jax

os.environ["JAXKNN_COMPILATION_CACHE"] = "off"
jax.config.update("jax_enable_x64", True)
