"""The robot-major history cache of ``jaxknn predict``: the same arrays as a fresh read, a new
read whenever the file changes, nothing kept for small histories in the default folder."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.cli.parser import DEFAULT_EPOCHS, DEFAULT_MAX_STEPS
from jaxknn.io import history_cache
from jaxknn.io.dataset import read_swarm
from jaxknn.learned import TrainConfig
from tests.helpers import write_foreign


def _same(a: history_cache.RobotMajor, b: history_cache.RobotMajor) -> None:
    for name in history_cache.ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(a, name).dtype == getattr(b, name).dtype
    assert (a.pitch_mm, a.alpha_arm_mm, a.beta_arm_mm) == (
        b.pitch_mm,
        b.alpha_arm_mm,
        b.beta_arm_mm,
    )


def test_cached_history_equals_a_fresh_read(tmp_path, monkeypatch):
    data = tmp_path / "d.h5"
    write_foreign(data)
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", str(tmp_path / "cache"))
    fresh = history_cache.from_swarm(read_swarm(data, require_labels=True))
    first = history_cache.read_history(data)
    assert len(list((tmp_path / "cache").iterdir())) == 1
    second = history_cache.read_history(data)  # from the cache
    assert isinstance(second.x, np.memmap)
    _same(fresh, first)
    _same(fresh, second)
    write_foreign(data, seed=3)  # rewritten: another key, read again
    changed = history_cache.read_history(data)
    _same(history_cache.from_swarm(read_swarm(data, require_labels=True)), changed)
    assert len(list((tmp_path / "cache").iterdir())) == 2


def test_cache_off_and_small_histories(tmp_path, monkeypatch):
    data = tmp_path / "d.h5"
    write_foreign(data)
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", "off")
    assert history_cache.cache_folder() == (None, False)
    history_cache.read_history(data)
    monkeypatch.delenv("JAXKNN_HISTORY_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    history_cache.read_history(data)  # 19 x 80: below MIN_ELEMENTS, not kept
    assert not (tmp_path / "xdg" / "jaxknn" / "history").exists() or not list(
        (tmp_path / "xdg" / "jaxknn" / "history").iterdir()
    )


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX ownership")
def test_untrusted_cache_is_not_read(tmp_path, monkeypatch):
    data, cache = tmp_path / "d.h5", tmp_path / "cache"
    write_foreign(data)
    cache.mkdir()
    cache.chmod(0o777)  # writable by others: never read from, never written to
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", str(cache))
    history_cache.read_history(data)
    assert list(cache.iterdir()) == []


def test_predict_from_the_cache_is_the_same(tmp_path, monkeypatch, capsys):
    data, plan = tmp_path / "d.h5", tmp_path / "plan.h5"
    write_foreign(data)
    write_foreign(plan, n_configs=3, labelled=False, seed=1)
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", str(tmp_path / "cache"))
    outputs = []
    for name in ("a", "b"):
        argv = ["predict", "--history", str(data), "--plan", str(plan), "--k", "5", "--quiet"]
        assert main([*argv, "--json", str(tmp_path / f"{name}.json")]) == 0
        payload = json.loads((tmp_path / f"{name}.json").read_text())
        outputs.append({k: payload[k] for k in ("probability", "prediction", "predicted_rate")})
    assert outputs[0] == outputs[1]
    capsys.readouterr()


def test_evaluate_from_the_cache_is_the_same(tmp_path, monkeypatch, capsys):
    data = tmp_path / "d.h5"
    write_foreign(data)
    argv = ["evaluate", str(data), "--k", "5", "--iterations", "3", "--test-size", "8", "--quiet"]
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", "off")
    assert main([*argv, "--json", str(tmp_path / "file.json")]) == 0
    monkeypatch.setenv("JAXKNN_HISTORY_CACHE", str(tmp_path / "cache"))
    for name in ("stored", "cached"):
        assert main([*argv, "--json", str(tmp_path / f"{name}.json")]) == 0
    results = [
        json.loads((tmp_path / f"{n}.json").read_text()) for n in ("file", "stored", "cached")
    ]
    for key in ("metrics", "observation", "baselines"):
        assert results[0][key] == results[1][key] == results[2][key]
    capsys.readouterr()


def test_parser_default_epochs_and_steps_are_the_trainers():
    assert DEFAULT_EPOCHS == TrainConfig().epochs
    assert DEFAULT_MAX_STEPS == TrainConfig().max_steps
