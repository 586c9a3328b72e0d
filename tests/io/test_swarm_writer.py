"""SwarmWriter: create, append, resume, refuse, finish (the one writer of growing swarm files)."""

import h5py
import numpy as np
import pytest

from jaxknn.io.atomic import partial_path
from jaxknn.io.dataset import SCHEMA, read_meta, read_swarm
from jaxknn.io.swarm_writer import PartialFileMismatchError, SwarmHeader, SwarmRows, SwarmWriter
from jaxknn.layout import hex_lattice

CENTERS = hex_lattice(3)


def header(**arguments):
    return SwarmHeader(
        centers=CENTERS, pitch_mm=25.26, alpha_arm_mm=8.0, beta_arm_mm=17.0, n_configs=3,
        generator="test", seed=4, command="jaxknn simulate", arguments={"seed": 4, **arguments},
    )  # fmt: skip


def rows(m, reach):
    n = len(CENTERS)
    return SwarmRows(
        targets=np.broadcast_to(CENTERS + [reach, 0.0], (m, n, 2)).astype(np.float32),
        converged=np.ones((m, n), bool),
        parity=np.ones((m, n), np.int8), priority=np.full((m, n), 2, np.int8),
        assigned=np.ones((m, n), bool), steps_to_converge=np.full((m, n), 7, np.int32),
        final_angles=np.zeros((m, n, 2), np.float32), min_distance=np.full(m, 3.5, np.float32),
        guard_hits=np.zeros(m, np.int32),
    )  # fmt: skip


def test_create_append_resume_finish(tmp_path):
    path = tmp_path / "s.h5"
    with SwarmWriter.open(path, header()) as writer:
        assert writer.completed == 0
        writer.append(rows(2, 12.0))
    assert partial_path(path).exists() and not path.exists()  # interrupted: the partial stays
    with SwarmWriter.open(path, header()) as writer:
        assert writer.completed == 2
        writer.append(rows(1, 20.0))
        assert writer.finish() == path
    assert not partial_path(path).exists()
    swarm = read_swarm(path, require_labels=True)
    assert swarm.n_configs == 3 and swarm.seed == 4 and swarm.generator == "test"
    assert swarm.targets[:, 0, 0].tolist() == [12.0, 12.0, 20.0]  # robot 0 at the origin
    assert (swarm.priority == 2).all() and swarm.converged.all()
    assert read_meta(path, "meta/steps_to_converge", (3, 3)).tolist() == [[7, 7, 7]] * 3
    with h5py.File(path, "r") as h5:
        assert h5.attrs["schema"] == SCHEMA and h5.attrs["completed_configs"] == 3
        assert h5.attrs["command"] == "jaxknn simulate"
        assert h5["targets"].compression == "gzip" and h5["targets"].chunks[1:] == (3, 2)


def test_other_arguments_are_refused_naming_the_difference(tmp_path):
    path = tmp_path / "s.h5"
    SwarmWriter.open(path, header()).close()
    with pytest.raises(PartialFileMismatchError, match="differs in: seed"):
        SwarmWriter.open(path, header(seed=5))


def test_an_incomplete_header_is_dropped_not_resumed(tmp_path):
    path = tmp_path / "s.h5"
    with h5py.File(partial_path(path), "w") as h5:
        h5.attrs["schema"] = SCHEMA  # no completed_configs: a header that never finished
    with SwarmWriter.open(path, header(other=1)) as writer:
        assert writer.completed == 0
