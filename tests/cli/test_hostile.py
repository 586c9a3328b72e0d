"""Hostile files and arguments (issue 11): each is refused with exit code 2 and one line on
stderr naming the file or the argument, never a traceback; no command changes its inputs.

Files are made with plain h5py from a valid ``good.h5`` (configurations copied from the embedded
dataset), as another tool or an attacker would make them.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxknn.cli import main
from jaxknn.io.dataset import default_dataset_path

N_GOOD = 60  # configurations in good.h5: small, so every case is fast
FAST = ["--iterations", "2", "--test-size", "8", "--quiet", "--no-baselines"]


@pytest.fixture(scope="module")
def embedded() -> dict:
    """The first N_GOOD configurations of the embedded dataset, as plain arrays."""
    with h5py.File(default_dataset_path(), "r") as f:
        arrays = {name: f[name][:N_GOOD] for name in ("targets", "converged", "assigned")}
        arrays["parity"], arrays["priority"] = f["parity"][:N_GOOD], f["priority"][:N_GOOD]
        arrays["centers"] = f["layout/centers"][()]
        arrays["final_angles"] = f["meta/final_angles"][:N_GOOD]
        arrays["min_distance"] = f["meta/min_distance"][:N_GOOD]
        arrays["attrs"] = {k: f.attrs[k] for k in ("pitch_mm", "alpha_arm_mm", "beta_arm_mm")}
    return arrays


def write_good(path: Path, arrays: dict, labelled: bool = True) -> Path:
    """A valid jaxknn.swarm/1 file written with plain h5py."""
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "jaxknn.swarm/1"
        for key, value in arrays["attrs"].items():
            f.attrs[key] = value
        f.attrs["seed"] = 0
        f["layout/centers"] = arrays["centers"]
        f["targets"] = arrays["targets"]
        f["assigned"] = arrays["assigned"]
        f["parity"], f["priority"] = arrays["parity"], arrays["priority"]
        f["meta/final_angles"] = arrays["final_angles"]
        f["meta/min_distance"] = arrays["min_distance"]
        if labelled:
            f.attrs["generator"] = "jaxknn.simulate (copied)"
            f["converged"] = arrays["converged"]
    return path


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_refused(code: int, err: str, needle: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err
    assert needle in err, err


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- hostile files
def _raw_bytes(name: str, byte: int) -> Callable[[h5py.File], None]:
    """A bool dataset whose first entry holds a raw byte other than 0 / 1."""

    def edit(f: h5py.File) -> None:
        values = f[name][()].astype(np.int8)
        values[0, 0] = byte
        del f[name]
        ds = f.create_dataset(name, data=values.astype(bool))
        ds.id.write(h5py.h5s.ALL, h5py.h5s.ALL, values, mtype=ds.id.get_type())

    return edit


def _enum_converged(f: h5py.File) -> None:
    values = f["converged"][()].astype(np.int8)
    values[3, 4] = 2
    del f["converged"]
    kind = h5py.enum_dtype({"NO": 0, "YES": 1, "MAYBE": 2}, basetype="i1")
    f.create_dataset("converged", data=values, dtype=kind)


def _replace(name: str, make: Callable[[h5py.File, np.ndarray], None]):
    def edit(f: h5py.File) -> None:
        values = f[name][()]
        del f[name]
        make(f, values)

    return edit


def _virtual_missing_source(f: h5py.File, values: np.ndarray) -> None:
    layout = h5py.VirtualLayout(shape=values.shape, dtype=bool)
    layout[:] = h5py.VirtualSource("no-such-source.h5", "converged", shape=values.shape)
    f.create_virtual_dataset("converged", layout, fillvalue=True)


def _external_storage(f: h5py.File, values: np.ndarray) -> None:
    raw = Path(f.filename).with_suffix(".raw")
    raw.write_bytes(values.astype("<f8").tobytes())
    f.create_dataset("targets", values.shape, "<f8", external=[(raw.name, 0, values.nbytes * 2)])


def _huge_declared(f: h5py.File, values: np.ndarray) -> None:
    n = values.shape[1]
    f.create_dataset("targets", shape=(10**12, n, 2), dtype="f4", chunks=(1, n, 2))


def _attr(name: str, value) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        f.attrs[name] = value

    return edit


def _text_attr(name: str, raw: bytes, utf8: bool) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        if utf8:
            f.attrs.create(name, raw, dtype=h5py.string_dtype("utf-8"))
        else:
            f.attrs[name] = np.bytes_(raw)

    return edit


def _far_target(value: float):
    def edit(f: h5py.File) -> None:
        values = f["targets"][()].astype(np.float64)
        values[5, 7, 0] = value
        del f["targets"]
        f["targets"] = values

    return edit


def _far_center(f: h5py.File) -> None:
    centers = f["layout/centers"][()]
    centers[2, 1] = 3e7
    del f["layout/centers"]
    f["layout/centers"] = centers


def _link(name: str, link) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        if name in f or f.get(name, getlink=True) is not None:
            del f[name]
        f[name] = link

    return edit


def _soft_loop(f: h5py.File) -> None:
    f["meta/a"] = h5py.SoftLink("/meta/b")
    f["meta/b"] = h5py.SoftLink("/meta/a")


def _final_angles(make) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        values = f["meta/final_angles"][()]
        del f["meta/final_angles"]
        make(f, values)

    return edit


def _nan_angles(f, values):
    values[0, 3] = np.nan
    f["meta/final_angles"] = values


HOSTILE_FILES = {
    "converged byte 2": ("evaluate", _raw_bytes("converged", 2), "/converged"),
    "converged byte 0xff": ("info", _raw_bytes("converged", -1), "/converged"),
    "assigned byte 2": ("info", _raw_bytes("assigned", 2), "/assigned"),
    "enum converged 2": ("info", _enum_converged, "/converged"),
    "virtual converged": (
        "info", _replace("converged", _virtual_missing_source), "virtual dataset"
    ),
    "external storage": ("info", _replace("targets", _external_storage), "external files"),
    "external link targets": (
        "info", _link("targets", h5py.ExternalLink("other.h5", "/targets")), "external link"
    ),
    "dangling external link": (
        "info", _link("meta/x", h5py.ExternalLink("gone.h5", "/x")), "external link"
    ),
    "dangling soft link": ("info", _link("meta/x", h5py.SoftLink("/nowhere")), "/meta/x"),
    "soft-link loop": ("info", _soft_loop, "does not resolve"),
    "soft-link loop as targets": (
        "info", lambda f: (_soft_loop(f), _link("targets", h5py.SoftLink("/meta/a"))(f)),
        "does not resolve",
    ),
    "null targets": (
        "info",
        _replace("targets", lambda f, v: f.create_dataset("targets", data=h5py.Empty("f8"))),
        "null dataspace",
    ),
    "declared 10^12 targets": ("info", _replace("targets", _huge_declared), "memory"),
    "non-UTF-8 generator": ("info", _text_attr("generator", b"\xff\xfe", False), "/@generator"),
    "non-UTF-8 schema (vlen)": ("info", _text_attr("schema", b"jax\xffknn", True), "/@schema"),
    "non-UTF-8 generator (vlen)": (
        "info", _text_attr("generator", b"sim \xc3\x28", True), "/@generator"
    ),
    "seed inf": ("info", _attr("seed", np.inf), "/@seed"),
    "seed nan": ("info", _attr("seed", np.nan), "/@seed"),
    "seed 1.5": ("info", _attr("seed", 1.5), "/@seed"),
    "seed text": ("info", _attr("seed", "zero"), "/@seed"),
    "seed 2^70": ("info", _attr("seed", 2.0**70), "/@seed"),
    "alpha_arm_mm 1e200": ("info", _attr("alpha_arm_mm", 1e200), "/@alpha_arm_mm"),
    "pitch_mm text": ("info", _attr("pitch_mm", "wide"), "/@pitch_mm"),
    "pitch_mm complex": ("info", _attr("pitch_mm", 25 + 1j), "/@pitch_mm"),
    "target 1e38": ("evaluate", _far_target(1e38), "/targets"),
    "target 2e6 mm": ("info", _far_target(2e6), "/targets"),
    "centre 3e7 mm": ("info", _far_center, "/layout/centers"),
    "final angles NaN": ("show", _final_angles(_nan_angles), "/meta/final_angles"),
    "final angles wrong shape": (
        "show", _final_angles(lambda f, v: f.create_dataset("meta/final_angles", data=v[:, :5])),
        "/meta/final_angles",
    ),
    "final angles a group": (
        "show", _final_angles(lambda f, v: f.create_group("meta/final_angles")),
        "/meta/final_angles",
    ),
    "final angles text": (
        "show", _final_angles(lambda f, v: f.create_dataset("meta/final_angles", data="x")),
        "/meta/final_angles",
    ),
}  # fmt: skip


def _command(command: str, data: Path, tmp_path: Path) -> list:
    if command == "evaluate":
        return ["evaluate", data, *FAST]
    if command == "show":
        return ["show", data, "-o", tmp_path / "show.png"]
    return ["info", data, "--quiet", "--json", tmp_path / "info.json"]


@pytest.mark.parametrize("case", list(HOSTILE_FILES))
def test_hostile_files_are_refused_in_one_line(tmp_path, capsys, embedded, case):
    command, edit, needle = HOSTILE_FILES[case]
    data = write_good(tmp_path / "hostile.h5", embedded)
    with h5py.File(data, "a") as f:
        edit(f)
    before = sha(data)
    code, _, err = run(capsys, *_command(command, data, tmp_path))
    assert_refused(code, err, needle)
    assert str(data) in err
    assert sha(data) == before
    assert not (tmp_path / "info.json").exists() and not (tmp_path / "show.png").exists()


def test_soft_links_inside_the_file_may_stay(tmp_path, capsys, embedded):
    data = write_good(tmp_path / "linked.h5", embedded)
    with h5py.File(data, "a") as f:
        f.move("targets", "meta/stored_targets")
        f["targets"] = h5py.SoftLink("/meta/stored_targets")
    assert run(capsys, "info", data, "--quiet")[0] == 0


def test_raw_labels_are_read_as_stored(tmp_path, capsys, embedded):
    """The bool labels a valid file holds give the same answer read raw (no lost positives)."""
    data = write_good(tmp_path / "good.h5", embedded)
    out = tmp_path / "i.json"
    assert run(capsys, "info", data, "--quiet", "--json", out)[0] == 0
    counted = embedded["assigned"]
    expected = (embedded["converged"] & counted).sum() / counted.sum()
    assert json.loads(out.read_text())["dataset"]["convergence_rate"] == pytest.approx(expected)


def test_nan_min_distance_still_gives_json(tmp_path, capsys, embedded):
    data = write_good(tmp_path / "nan.h5", embedded)
    with h5py.File(data, "a") as f:
        f["meta/min_distance"][3] = np.nan
    out = tmp_path / "i.json"
    code, _, err = run(capsys, "info", data, "--quiet", "--json", out)
    assert code == 0, err
    clearance = json.loads(out.read_text())["dataset"]["clearance"]
    finite = embedded["min_distance"][np.arange(N_GOOD) != 3]
    assert clearance["closest_approach_min_mm"] == pytest.approx(float(finite.min()))


# ----------------------------------------------------------------------------- hostile arguments
HOSTILE_ARGUMENTS = {
    "evaluate --seed 10**23": (["evaluate", "{good}", "--seed", str(10**23)], "--seed"),
    "simulate --seed 10**23": (
        ["simulate", "--swarm", "7", "--configs", "2", "--seed", str(10**23), "-o", "{sim}"],
        "--seed",
    ),
    "sweep --q 1e-1000000": (["sweep", "{good}", "--q", "0:1:1e-1000000"], "--q"),
    "evaluate --iterations 1e9": (
        ["evaluate", "{good}", "--iterations", "1000000000", "--test-size", "8"],
        "--iterations 1000000000",
    ),
    "evaluate --memory-limit": (
        ["evaluate", "{good}", "--memory-limit", "0.0001", "--test-size", "8"], "--memory-limit"
    ),
    "sweep huge grid": (
        ["sweep", "{good}", "--k", "1:50", "--alpha", "0.5:2:0.005", "--beta", "0.5:2:0.005",
         "--q", "0:1:0.001", "--test-size", "8"],
        "the sweep needs about",
    ),
    "tune --test-size": (["tune", "{good}", "--test-size", "48"], "--test-size 48"),
    "show -o file.xyz": (["show", "{good}", "-o", "{tmp}/figure.xyz"], "figure.xyz"),
    "show --dpi 100000": (["show", "{good}", "-o", "{tmp}/f.png", "--dpi", "100000"], "--dpi"),
    "evaluate --json = input": (["evaluate", "{good}", "--json", "{good}"], "--json"),
    "evaluate --json = input via symlink": (["evaluate", "{good}", "--json", "{link}"], "--json"),
    "evaluate --json = input.partial": (
        ["evaluate", "{good}", "--json", "{good}.partial"], "--json"
    ),
    "evaluate --plots = input": (["evaluate", "{good}", "--plots", "{good}"], "--plots"),
    "info --json = embedded": (["info", "--json", str(default_dataset_path())], "--json"),
    "sweep --out = input": (["sweep", "{good}", "--out", "{good}"], "--out"),
    "sweep --out in a missing folder": (["sweep", "{good}", "--out", "{tmp}/no/x.h5"], "--out"),
    "sweep --out = --json": (
        ["sweep", "{good}", "--out", "{tmp}/s.h5", "--json", "{tmp}/s.h5"], "the same file"
    ),
    "predict --json = plan": (
        ["predict", "--history", "{good}", "--plan", "{plan}", "--json", "{plan}"], "--json"
    ),
    "predict --plot = history": (
        ["predict", "--history", "{good}", "--plan", "{plan}", "--plot", "{good}"], "--plot"
    ),
    "merge -o first input": (["merge", "{good}", "{plan}", "-o", "{good}"], "--output"),
    "merge -o over a simulation in progress": (
        ["merge", "{good}", "{good}", "-o", "{running}"], "unfinished simulation"
    ),
    "simulate --swarm 10**11": (
        ["simulate", "--swarm", str(10**11), "--configs", "2", "-o", "{sim}"], "--swarm"
    ),
    "info --json /dev/null": (["info", "{good}", "--json", os.devnull], "regular file"),
    "simulate -o a directory": (
        ["simulate", "--swarm", "7", "--configs", "2", "-o", "{tmp}"], "directory"
    ),
    "simulate --plan -o = plan": (["simulate", "--plan", "{plan}", "-o", "{plan}"], "--output"),
    "show -o = input": (["show", "{good}", "-o", "{good}"], "--output"),
    "tune --json = input": (["tune", "{good}", "--json", "{good}"], "--json"),
}  # fmt: skip


@pytest.fixture
def files(tmp_path, embedded) -> dict:
    """good.h5, a plan, a link to good.h5, a simulation in progress (running.h5.partial)."""
    good = write_good(tmp_path / "good.h5", embedded)
    plan = write_good(tmp_path / "plan.h5", {**embedded, "targets": embedded["targets"][:3],
                      "assigned": embedded["assigned"][:3], "parity": embedded["parity"][:3],
                      "priority": embedded["priority"][:3],
                      "final_angles": embedded["final_angles"][:3],
                      "min_distance": embedded["min_distance"][:3]}, labelled=False)  # fmt: skip
    (tmp_path / "link.json").symlink_to(good)
    with h5py.File(tmp_path / "running.h5.partial", "w") as f:
        f.attrs["simulate_arguments"] = "{}"
        f.attrs["completed_configs"] = 128
    return {
        "good": good,
        "plan": plan,
        "link": tmp_path / "link.json",
        "running": tmp_path / "running.h5",
        "sim": tmp_path / "sim.h5",
        "tmp": tmp_path,
    }


@pytest.mark.parametrize("case", list(HOSTILE_ARGUMENTS))
def test_hostile_arguments_are_refused_in_one_line(capsys, files, case):
    argv, needle = HOSTILE_ARGUMENTS[case]
    argv = [str(a).format(**files) for a in argv]
    inputs = [files["good"], files["plan"], files["tmp"] / "running.h5.partial"]
    before = [sha(p) for p in inputs]
    embedded_before = sha(default_dataset_path())
    code, _, err = run(capsys, *argv)
    assert_refused(code, err, needle)
    assert [sha(p) for p in inputs] == before
    assert sha(default_dataset_path()) == embedded_before
    assert not files["sim"].exists() and not Path(f"{files['sim']}.partial").exists()
    assert not (files["tmp"] / "running.h5").exists()


def test_tune_divergence_is_refused(capsys, files):
    argv = ["tune", files["good"], "--learning-rate", "1e30", "--steps", "3", *FAST[:4]]
    code, _, err = run(capsys, *argv, "--json", files["tmp"] / "t.json")
    assert_refused(code, err, "--learning-rate")
    assert not (files["tmp"] / "t.json").exists()


def test_merge_json_works(capsys, files):
    out, report = files["tmp"] / "m.h5", files["tmp"] / "m.json"
    code, _, err = run(capsys, "merge", files["good"], files["good"], "-o", out, "--json", report)
    assert code == 0, err
    provenance = json.loads(report.read_text())["provenance"]
    assert provenance["arguments"]["inputs"] == [str(files["good"])] * 2


# ----------------------------------------------------------------------------- inputs untouched
def test_every_command_leaves_its_inputs_byte_identical(capsys, files):
    good, plan, tmp = files["good"], files["plan"], files["tmp"]
    commands = [
        ["info", good, "--json", tmp / "i.json"],
        ["evaluate", good, *FAST, "--json", tmp / "e.json"],
        ["predict", "--history", good, "--plan", plan, "--quiet", "--json", tmp / "p.json"],
        ["sweep", good, "--k", "1:3", *FAST, "--out", tmp / "s.h5"],
        ["tune", good, "--steps", "3", *FAST[:4], "--quiet", "--json", tmp / "t.json"],
        ["merge", good, plan.with_name("good.h5"), "-o", tmp / "m.h5", "--quiet"],
        ["show", good, "-o", tmp / "show.png"],
    ]
    before = {p: sha(p) for p in (good, plan, default_dataset_path())}
    for argv in commands:
        code, _, err = run(capsys, *argv)
        assert code == 0, (argv, err)
        assert {p: sha(p) for p in before} == before, argv
    assert os.path.getsize(tmp / "m.h5") > 0
