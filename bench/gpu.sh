#!/usr/bin/env bash
# The first accelerator run, in one script of under 10 minutes (issue 14): checks that the
# machine has an accelerator, makes jaxknn importable from this tree (no network needed), then
# runs bench/gpu.py: exactness of the accelerator's XLA path against this machine's CPU (rows
# and decisions) and whole-command times of evaluate, sweep, predict, train and simulate at
# paper scale (487 robots x 10100 configurations). It writes its section of bench/RESULTS.md
# (naming the device) and a copy under $OUT (default bench/gpu_out).
#
#   bash bench/gpu.sh            # PYTHON=python3.11 bash bench/gpu.sh to pick the interpreter
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
OUT="${OUT:-bench/gpu_out}"
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
"$PY" - <<'PYCHECK'
import jax
backend = jax.default_backend()
if backend == "cpu":
    raise SystemExit("bench/gpu.sh: no accelerator here (JAX's default backend is the CPU)")
print("device:", jax.devices()[0].device_kind, f"({backend}),", len(jax.devices()), "device(s)")
PYCHECK
# jaxknn itself, from this tree, without dependencies (they must already be installed with a
# GPU-enabled jaxlib; the lent machines reach no network). PYTHONPATH covers a failed install.
"$PY" -m pip install --no-deps --no-build-isolation --quiet -e . 2>/dev/null || true
timeout 570 "$PY" bench/gpu.py --out "$OUT" 2>&1 | tee "$OUT/gpu.log"
