"""Which engine runs a simulation (``jaxknn.simulator.engines``), and what the choice changes."""

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxknn import kernels
from jaxknn.cli import main
from jaxknn.layout import hex_lattice
from jaxknn.simulator import controller as sim
from jaxknn.simulator import engines
from jaxknn.simulator.options import SimulationOptions

L1, L2, PITCH = 8.0, 17.0, 25.26
SEQUENTIAL = dict(order="sequential", priority_layer=True)


@pytest.fixture
def native_built():
    """Skip where the native simulator cannot be built here (no C++ compiler)."""
    failure = engines._native_failure()
    if failure is not None:
        pytest.skip(f"native simulator unavailable: {failure}")


def test_auto_takes_native_only_for_the_sequential_float64_order(native_built):
    assert engines.resolve_engine("auto", precision="float64", **SEQUENTIAL) == "native"
    assert engines.resolve_engine("auto", precision="float32", **SEQUENTIAL) == "jax"
    assert (
        engines.resolve_engine(
            "auto", order="synchronous", precision="float32", priority_layer=True
        )
        == "jax"
    )
    assert (
        engines.resolve_engine(
            "auto", order="sequential", precision="float64", priority_layer=False
        )
        == "jax"
    )
    assert engines.resolve_engine("jax", precision="float64", **SEQUENTIAL) == "jax"


def test_native_refuses_what_it_does_not_implement():
    with pytest.raises(ValueError, match="float64 only"):
        engines.resolve_engine("native", precision="float32", **SEQUENTIAL)
    with pytest.raises(ValueError, match="engine must be one of"):
        engines.resolve_engine("cuda", precision="float64", **SEQUENTIAL)


def test_auto_falls_back_to_jax_with_a_warning_where_the_build_fails(monkeypatch):
    monkeypatch.setattr(engines, "_native_failure", lambda: "no compiler (test)")
    engines._warn_fallback.cache_clear()
    with pytest.warns(RuntimeWarning, match="no compiler"):
        assert engines.resolve_engine("auto", precision="float64", **SEQUENTIAL) == "jax"
    with pytest.raises(kernels.NativeBuildError, match="no compiler"):
        engines.resolve_engine("native", precision="float64", **SEQUENTIAL)


def test_default_is_native_float64_and_agrees_with_the_jax_engine(native_built):
    c = hex_lattice(19)
    tg = sim.random_configurations(4, 0, 6, c, L1, L2)
    auto = sim.simulate_batch(tg, c, L1, L2)
    assert auto.final_angles.dtype == np.float64 and isinstance(auto.converged, np.ndarray)
    jax_run = sim.simulate_batch(tg, c, L1, L2, options=SimulationOptions(engine="jax"))
    np.testing.assert_array_equal(np.asarray(jax_run.converged), auto.converged)
    np.testing.assert_allclose(np.asarray(jax_run.final_angles), auto.final_angles, atol=1e-6)


def test_inside_a_user_jit_the_default_is_the_float32_jax_order():
    c = hex_lattice(7)
    tg = jnp.asarray(sim.random_configurations(1, 0, 2, c, L1, L2))
    traced = jax.jit(lambda t: sim.simulate_batch(t, c, L1, L2).converged)(tg)
    eager = sim.simulate_batch(
        tg, c, L1, L2, options=SimulationOptions(precision="float32")
    ).converged
    np.testing.assert_array_equal(np.asarray(traced), np.asarray(eager))


def test_the_file_names_its_engine(tmp_path, native_built):
    c = hex_lattice(7)
    out = sim.simulate_to_file(
        tmp_path / "a.h5", sim.SwarmInput(c, L1, L2, PITCH, n_configs=3, seed=2)
    )
    with h5py.File(out) as f:
        assert f.attrs["generator"].endswith("sequential order, float64, native engine)")
        assert '"engine": "native"' in f.attrs["simulate_arguments"]


def test_cli_refuses_native_for_the_synchronous_order(tmp_path, capsys):
    argv = ["simulate", "--swarm", "7", "--configs", "2", "--order", "synchronous",
            "--engine", "native", "-o", str(tmp_path / "a.h5")]  # fmt: skip
    assert main(argv) == 2
    assert "--engine native: runs the sequential order" in capsys.readouterr().err
    assert not (tmp_path / "a.h5").exists()
