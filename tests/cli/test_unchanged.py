"""Every number the CLI writes is the one it wrote before the package was redrawn (issue 12).

``tests/data/golden/`` holds the JSON (and HDF5) outputs of the commands in :data:`COMMANDS`,
written by the code of commit f7e2907, before the move into layers, with
``PYTHONPATH=<that checkout> python tests/cli/test_unchanged.py --write tests/data/golden``. The
test runs the same commands through ``jaxknn.cli.main`` and compares every value, except
wall-clock times and the paths and versions of the provenance block. Integers, booleans and
strings must be equal; floats equal to 1e-12 relative (a refactoring may regroup a sum, not
change a result). ``history.h5`` is the first 600 configurations of the embedded dataset of
f7e2907 (the embedded dataset itself may be re-made); ``plan.h5`` is a 5-configuration plan on
its layout, made there by ``jaxknn simulate --swarm 116 --configs 5 --seed 3``.

Rewritten since, on purpose (``--write tests/data/golden --only NAME ...``): ``evaluate``,
``evaluate_global``, ``predict``, ``tune`` and ``tune_robot`` at 2026-12-16, when Gamma's
division by eta became a true division in a batch (XLA had multiplied by 1/eta there, so a
sweep's Gamma and an evaluation's differed by an ulp and at ties, 3/5 against q = 0.6): the
floats moved by at most 9e-7 relative (float32), no count, decision or integer changed.
``train`` and ``evaluate_learned`` at 2026-12-16 (session 9), when the network's first message
layer multiplied its node terms once per robot (``h_i W_1 + (h W_2)_j``, not the concatenation
times W) and the features wrote plane dot products out: the same formulas (tested against the
concatenation in NumPy float64), rounded otherwise in float32. Training drifts from there: the
final validation loss moved by 5e-5 relative, the threshold by 3e-5, and the 2-epoch
evaluation's pooled counts over 5916 robots by a few (tp 3330 -> 3334, fp 308 -> 305).
``train`` at 2026-12-19 (session 11), when training took several layouts (issue 26): the model
file's record gained ``layouts`` and lists ``batch_configurations`` per layout, and the
standardisation sample became 258 configurations of 116 robots (30 000 robots) where it was
256: the validation loss moved by 2e-5 relative, the threshold by 1e-4, its balanced accuracy
from 0.7643 to 0.7637.

Tiers (issue 25): the goldens were written on one CPU, and XLA's float32 code differs by
instruction set, so a float is compared at :data:`TIGHT`'s 1e-5 relative, integers, booleans
and strings exactly. A training run (``train``, ``evaluate_learned``) amplifies those last bits
over its steps: its outcome is compared by structure (every key, every HDF5 object, shape and
dtype), its metrics to :data:`TRAINED`'s stated margins. Bit-identity from a seed on one
machine is tested apart (``tests/learned/test_learned.py``,
``test_training_is_bit_identical_from_a_seed``).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path
from typing import NamedTuple

import h5py
import jax
import numpy as np
import pytest

GOLDEN = Path(__file__).parents[1] / "data" / "golden"
SEQ_F32 = ["--order", "sequential", "--precision", "float32"]
COMMANDS: dict[str, list[str]] = {
    "info": ["info", "{history}"],
    "evaluate": ["evaluate", "{history}", "--iterations", "3"],
    "evaluate_global": [
        "evaluate", "{history}", "--iterations", "2", "--global-distance", "--baselines", "all",
        "--k", "7", "--q", "0.6", "--alpha", "0.5",
    ],
    "evaluate_learned": [
        "evaluate", "{history}", "--iterations", "1", "--predictor", "learned", "--epochs", "2",
    ],
    "sweep": [
        "sweep", "{history}", "--k", "1:8", "--alpha", "0.5:1.5:0.5", "--beta", "0.5:1:0.5",
        "--q", "0.4:0.6:0.1", "--iterations", "2", "--out", "{tmp}/sweep.h5",
    ],
    "sweep_tpr": [
        "sweep", "{history}", "--k", "1:8", "--alpha-equals-beta", "--alpha", "0.5:2:0.5",
        "--iterations", "2", "--tpr-floor", "0.8",
    ],
    "tune": ["tune", "{history}", "--steps", "10", "--iterations", "2"],
    "tune_robot": [
        "tune", "{history}", "--params", "per-robot", "--steps", "5", "--objective", "f1",
        "--iterations", "2",
    ],
    "predict": ["predict", "--history", "{history}", "--plan", "{plan}", "--min-rate", "0.7"],
    "train": ["train", "{history}", "--epochs", "2", "-o", "{tmp}/model.h5"],
    "simulate_synchronous": [
        "simulate", "--swarm", "37", "--configs", "3", "--seed", "5", "--order", "synchronous",
        "-o", "{tmp}/synchronous.h5",
    ],
    "simulate_sequential": [
        "simulate", "--swarm", "37", "--configs", "3", "--seed", "5", *SEQ_F32,
        "-o", "{tmp}/sequential.h5",
    ],
}  # fmt: skip
OUTPUTS = {
    "sweep": "sweep.h5", "train": "model.h5", "simulate_synchronous": "synchronous.h5",
    "simulate_sequential": "sequential.h5",
}  # fmt: skip
IGNORED_KEYS = {"seconds", "provenance", "path", "output", "command"}
IGNORED_ATTRIBUTES = {"command"}
# Generator 0.3.0 (float64 and the native engine by default) names its version and engine in
# the file: the generator string and the resume fingerprint are compared without them.
VERSIONED = ("0.2.0", "0.3.0")
ENGINE_SUFFIX = ", jax engine)"
ADDED_KEYS = {"auc"}  # the sweep's AUC, once null without --plots, now always there


def _unversioned(key: str, value):
    """An attribute as it compares across generator versions (see :data:`VERSIONED`)."""
    if key == "generator":
        return str(value).replace(VERSIONED[1], VERSIONED[0]).replace(ENGINE_SUFFIX, ")")
    if key == "simulate_arguments":
        arguments = json.loads(value)
        return json.dumps({k: v for k, v in arguments.items() if k not in ("generator", "engine")})
    return value


@pytest.fixture
def as_a_user_runs_it():
    """The CLI in JAX's default precision (the test suite turns x64 on in conftest)."""
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", True)


def run(name: str, tmp: Path) -> dict:
    """Run one command of COMMANDS in-process, its JSON written under ``tmp``; the JSON."""
    from jaxknn.cli import main

    words = {
        "tmp": str(tmp),
        "history": str(GOLDEN / "history.h5"),
        "plan": str(GOLDEN / "plan.h5"),
    }
    argv = [w.format(**words) for w in COMMANDS[name]]
    out = tmp / f"{name}.json"
    assert main([*argv, "--json", str(out), "--quiet"]) in (0, None)
    return json.loads(out.read_text())


class Tolerance(NamedTuple):
    """How closely an output must match its golden: floats to ``rel`` relative (``abs`` near
    zero), integers to ``count`` relative (0: exactly), HDF5 float datasets by value or, where
    ``values`` is False, by shape and dtype only."""

    rel: float
    abs: float
    count: float
    values: bool


TIGHT = Tolerance(rel=1e-5, abs=1e-9, count=0.0, values=True)  # XLA float32 across CPUs
# A 2-epoch training run: its validation figures moved by up to 2.5e-4 relative between an AMD
# and an Intel machine (issue 25), its 2-epoch evaluation's pooled counts by a few of 5916. A
# learning rate 10 % higher moves them by 1.2e-3 to 3e-3: 1e-3 tells the two apart.
TRAINED = Tolerance(rel=1e-3, abs=1e-6, count=5e-3, values=False)
TOLERANCES = {"train": TRAINED, "evaluate_learned": TRAINED}


def _close(new, old, tol: Tolerance) -> bool:
    if isinstance(old, float) and isinstance(new, float):
        both_nan = math.isnan(old) and math.isnan(new)
        return both_nan or math.isclose(new, old, rel_tol=tol.rel, abs_tol=tol.abs)
    if isinstance(old, int) and type(new) is type(old) and not isinstance(old, bool):
        return abs(new - old) <= tol.count * abs(old)
    return new == old and type(new) is type(old)


def differences(new, old, where: str = "", tol: Tolerance = TIGHT) -> list[str]:
    """Where two JSON values differ (ignoring :data:`IGNORED_KEYS`), as ``path: new != old``."""
    if isinstance(old, dict) and isinstance(new, dict):
        keys = (set(old) | set(new)) - IGNORED_KEYS
        keys -= {k for k in ADDED_KEYS if old.get(k) is None}
        pairs = [(new.get(k), old.get(k), f"{where}/{k}") for k in sorted(keys)]
        return [d for a, b, w in pairs for d in differences(a, b, w, tol)]
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        pairs = [(a, b, f"{where}[{i}]") for i, (a, b) in enumerate(zip(new, old, strict=True))]
        return [d for a, b, w in pairs for d in differences(a, b, w, tol)]
    return [] if _close(new, old, tol) else [f"{where}: {new!r} != {old!r}"]


def _json_text(u: np.ndarray):
    """The value of a JSON object or list held as a string attribute, else None."""
    if u.dtype.kind not in "UOS" or u.shape != ():
        return None
    text = u.item().decode() if isinstance(u.item(), bytes) else str(u.item())
    try:
        value = json.loads(text)
    except ValueError:
        return None
    return value if isinstance(value, (dict, list)) else None


def _same_values(u: np.ndarray, v: np.ndarray, tol: Tolerance) -> bool:
    texts = _json_text(u), _json_text(v)
    if texts[0] is not None and texts[1] is not None:  # a record: compared value by value
        return differences(*texts, tol=tol) == []
    if u.shape != v.shape or u.dtype != v.dtype:
        return False
    if u.dtype.kind == "f":
        return not tol.values or np.allclose(u, v, rtol=tol.rel, atol=tol.abs, equal_nan=True)
    return np.array_equal(u, v)


def file_differences(new: Path, old: Path, tol: Tolerance = TIGHT) -> list[str]:
    """Datasets and attributes of two HDF5 files that differ (floats to ``tol``)."""
    found: list[str] = []
    with h5py.File(new, "r") as a, h5py.File(old, "r") as b:
        names: dict[str, set[str]] = {"new": set(), "old": set()}
        a.visit(names["new"].add)
        b.visit(names["old"].add)
        if names["new"] != names["old"]:
            found.append(f"objects: {sorted(names['new'] ^ names['old'])}")
        for name in sorted(names["new"] & names["old"]):
            x, y = a[name], b[name]
            if isinstance(y, h5py.Dataset):
                if not _same_values(x[()], y[()], tol):
                    found.append(f"{name}: values differ")
        for name in sorted(names["new"] & names["old"]) + ["/"]:
            for key in set(a[name].attrs) | set(b[name].attrs):
                if key in IGNORED_ATTRIBUTES:
                    continue
                u, v = (np.asarray(_unversioned(key, f[name].attrs.get(key))) for f in (a, b))
                if not _same_values(u, v, tol):
                    found.append(f"{name}@{key}: {u!r} != {v!r}")
    return found


SLOW = {"evaluate_learned"}  # ~25 s quiet; `train` keeps the learned predictor in the default run


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=[pytest.mark.slow] * (n in SLOW)) for n in sorted(COMMANDS)]
)
def test_outputs_unchanged(name, tmp_path, as_a_user_runs_it):
    new = run(name, tmp_path)
    old = json.loads((GOLDEN / f"{name}.json").read_text())
    tol = TOLERANCES.get(name, TIGHT)
    assert differences(new, old, tol=tol) == []
    if name in OUTPUTS:
        assert file_differences(tmp_path / OUTPUTS[name], GOLDEN / OUTPUTS[name], tol) == []


def test_tolerances_hold_their_tiers():
    """A float within 1e-5 relative passes the tight tier and one beyond fails; integers are
    exact there and within 0.5 % for a training run; strings are exact everywhere."""
    assert differences({"x": 1.0 + 5e-6}, {"x": 1.0}) == []
    assert differences({"x": 1.0 + 5e-5}, {"x": 1.0})
    assert differences({"n": 3331}, {"n": 3330})
    assert differences({"n": 3334}, {"n": 3330}, tol=TRAINED) == []
    assert differences({"n": 3400}, {"n": 3330}, tol=TRAINED)
    assert differences({"s": "a"}, {"s": "b"}, tol=TRAINED)
    assert differences({"b": True}, {"b": False}, tol=TRAINED)


def test_comparison_sees_a_changed_number():
    old = {"metrics": {"tp": 3, "tpr": 0.5, "seconds": 1.0}, "rates": [0.1, 0.2]}
    assert differences(old, old) == []
    assert differences({**old, "seconds": 9.0}, old) == []
    assert differences({"metrics": {"tp": 3, "tpr": 0.5 + 1e-4}, "rates": [0.1, 0.2]}, old)
    assert differences({"metrics": {"tp": 4, "tpr": 0.5}, "rates": [0.1, 0.2]}, old)
    assert differences({"metrics": {"tp": 3, "tpr": 0.5}, "rates": [0.1]}, old)
    assert differences({**old, "auc": 0.7}, {**old, "auc": None}) == []
    assert differences(old, {**old, "auc": 0.7})
    before = "jaxknn.simulate 0.2.0 (DNF, priority layer on, sequential order)"
    after = before.replace("0.2.0", "0.3.0")[:-1] + ", jax engine)"
    assert _unversioned("generator", after) == before
    assert _unversioned("generator", before[:-1] + ", float64, native engine)") != before


def _write(folder: Path, only: list[str] | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    work = folder / "_work"
    for name in only or COMMANDS:
        work.mkdir(exist_ok=True)
        result = run(name, work)
        (folder / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
        if name in OUTPUTS:
            shutil.copy(work / OUTPUTS[name], folder / OUTPUTS[name])
        shutil.rmtree(work)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, required=True, help="folder of the golden files")
    parser.add_argument("--only", nargs="+", choices=sorted(COMMANDS), help="these commands")
    arguments = parser.parse_args()
    _write(arguments.write, arguments.only)
    sys.exit(0)
