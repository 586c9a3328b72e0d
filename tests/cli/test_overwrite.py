"""A finished HDF5 output is never replaced silently (issue 25): simulate, train, merge, sweep
--out and replan refuse an existing file in one line with exit 2 unless --overwrite is given;
JSON reports are replaced as before."""

from __future__ import annotations

import pytest

from jaxknn.cli import main
from jaxknn.io.dataset import file_sha256


def _simulate(path, seed: int, *extra: str) -> int:
    argv = ["simulate", "--swarm", "7", "--configs", "2", "--seed", str(seed), "-o", str(path)]
    return main([*argv, "--quiet", *extra])


def test_simulate_refuses_to_replace_a_finished_dataset(tmp_path, capsys):
    path = tmp_path / "d.h5"
    assert _simulate(path, 7) == 0
    kept = file_sha256(path)
    assert _simulate(path, 8) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert file_sha256(path) == kept
    assert _simulate(path, 8, "--overwrite") == 0
    assert file_sha256(path) != kept


@pytest.mark.parametrize("command", ["merge", "sweep", "train"])
def test_other_hdf5_outputs_refuse_too(tmp_path, capsys, command):
    data = tmp_path / "d.h5"
    assert _simulate(data, 1) == 0
    existing = tmp_path / "existing.h5"
    existing.write_bytes(b"finished work")
    flag = "--out" if command == "sweep" else "-o"
    argv = {"merge": ["merge", str(data), str(data)],
            "sweep": ["sweep", str(data), "--k", "1:2", "--iterations", "1", "--test-size", "1"],
            "train": ["train", str(data), "--epochs", "1"]}[command]  # fmt: skip
    assert main([*argv, flag, str(existing), "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert existing.read_bytes() == b"finished work"


def test_a_json_report_is_replaced_as_before(tmp_path):
    report = tmp_path / "r.json"
    report.write_text("{}")
    assert main(["info", "--json", str(report), "--quiet"]) == 0
    assert report.read_text() != "{}"
