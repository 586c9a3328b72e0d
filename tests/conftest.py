"""Test-wide settings: the JAX path runs in float64 so it can be held to the reference at 1e-9,
the CLI's persistent compilation cache stays off and the fused CPU kernel is built in a
temporary folder (tests leave nothing in the user's home)."""

import atexit
import os
import shutil
import tempfile

import jax

os.environ["JAXKNN_COMPILATION_CACHE"] = "off"
os.environ["JAXKNN_NATIVE_DIR"] = tempfile.mkdtemp(prefix="jaxknn-native-")
atexit.register(shutil.rmtree, os.environ["JAXKNN_NATIVE_DIR"], ignore_errors=True)
jax.config.update("jax_enable_x64", True)
