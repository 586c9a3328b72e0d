"""The command line's grammar: argument types, and the parser of every command (no JAX is
imported here, so ``--help`` is quick and the device count can still be set)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from jaxknn import __version__, limits
from jaxknn.options import BaselineLevel, Objective, Parametrisation, PredictorKind, choices

EXIT_USAGE = 2
SEED_RANGE = (-(2**63), 2**63 - 1)  # what jax.random.key takes
MAX_DPI = 1200
DEFAULT_EPOCHS = 30  # TrainConfig().epochs, kept here so that parsing imports no JAX (tested)
DATA_HELP = "dataset (default: the embedded one)"


class UsageError(ValueError):
    """Input the command refuses: reported as one line with exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2 (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _checked(convert, expected: str, ok):
    """An argument type: ``convert`` the text, refused unless ``ok`` (one line naming the flag)."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


positive_int = _checked(int, "a positive integer", lambda v: v >= 1)
positive_finite = _checked(float, "a finite number > 0", lambda v: math.isfinite(v) and v > 0)
unit_interval = _checked(float, "a number in [0, 1]", lambda v: 0.0 <= v <= 1.0)
seed_int = _checked(int, "an integer in the 64-bit range of a seed",  # what jax.random.key takes
                    lambda v: SEED_RANGE[0] <= v <= SEED_RANGE[1])  # fmt: skip
dpi_int = _checked(int, f"1 to {MAX_DPI} dots per inch", lambda v: 1 <= v <= MAX_DPI)


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    parser.add_argument(
        "--memory-limit", type=positive_finite, metavar="GB",
        help=f"refuse work estimated to need more (default {limits.DEFAULT_SHARE:.0%}% of memory)",
    )  # fmt: skip


def _add_radius(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--radius-factor", type=positive_finite, default=1.5,
        help="neighbours are closer than this many pitches (default 1.5)",
    )  # fmt: skip


RADIUS_COMMANDS = ("info", "evaluate", "predict", "sweep", "tune")  # those with neighbourhoods


def _add_cv(parser, iterations: bool = True) -> None:
    if iterations:
        parser.add_argument("--iterations", type=positive_int, default=15)
        parser.add_argument("--test-size", type=positive_int, default=51)
    parser.add_argument("--seed", type=seed_int, default=0)


def _add_search(parser, chunk: int, help_texts: bool = False) -> None:
    helps = ("the paper's unlocalised Delta", "compute in float64", "test configurations per step")
    helps = helps if help_texts else (None, None, None)
    parser.add_argument("--global-distance", action="store_true", help=helps[0])
    parser.add_argument("--float64", action="store_true", help=helps[1])
    parser.add_argument("--chunk", type=positive_int, default=chunk, help=helps[2])


def _add_setting(parser, with_cv: bool) -> None:
    parser.add_argument("--k", type=positive_int, default=13, help="neighbours (default 13)")
    parser.add_argument("--alpha", type=positive_finite, default=1.0, help="total corrector")
    parser.add_argument("--beta", type=positive_finite, default=1.0, help="partial corrector")
    parser.add_argument("--q", type=unit_interval, default=0.5, help="decision threshold")
    if with_cv:
        _add_cv(parser)
    _add_search(parser, 8, help_texts=True)


def _add_baselines(parser, plots: str = "write PNG figures here") -> None:
    parser.add_argument("--plots", type=Path, metavar="DIR", help=plots)
    parser.add_argument("--no-baselines", action="store_true", help=argparse.SUPPRESS)
    # (before --baselines: it skipped the global distance, now the default)
    parser.add_argument(
        "--baselines", choices=choices(BaselineLevel), default="cheap",
        help="cheap (default): always converges and the training rate, from label counts; all: "
        "also the paper's global distance (a second full search); none",
    )  # fmt: skip


def _add_epochs(parser) -> None:
    parser.add_argument(
        "--epochs", type=positive_int, default=DEFAULT_EPOCHS,
        help=f"most training epochs (early stopping on a validation split; default "
        f"{DEFAULT_EPOCHS})",
    )  # fmt: skip


def _evaluate_and_predict(commands) -> None:
    evaluate = commands.add_parser("evaluate", help="Monte Carlo cross-validation")
    evaluate.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    _add_setting(evaluate, with_cv=True)
    _add_baselines(evaluate)
    evaluate.add_argument(
        "--predictor", choices=choices(PredictorKind), default="knn",
        help="learned: also train the learned predictor on every split, beside the k-NN",
    )  # fmt: skip
    _add_epochs(evaluate)
    predict = commands.add_parser("predict", help="predict a plan from a history or a model")
    source = predict.add_mutually_exclusive_group(required=True)
    source.add_argument("--history", type=Path, help="labelled history (the k-NN)")
    source.add_argument("--model", type=Path, help="model file of `jaxknn train`")
    predict.add_argument("--plan", required=True, type=Path)
    _add_setting(predict, with_cv=False)
    predict.add_argument("--plot", type=Path, metavar="FILE", help="focal-plane map (PNG)")
    predict.add_argument("--min-rate", type=unit_interval, help="worth executing at this rate")
    predict.add_argument(
        "--min-priority", type=int, choices=(1, 2, 3, 4), help="count only priority >= P"
    )


def _sweep_and_tune(commands) -> None:
    sweep = commands.add_parser("sweep", help="grid over k, alpha, beta, q from one search")
    sweep.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    sweep.add_argument("--k", default="1:64", help="range a:b[:step], b included (default 1:64)")
    sweep.add_argument("--alpha", default="1", help="range (default 1)")
    sweep.add_argument("--beta", help="range (default 1)")
    sweep.add_argument("--q", default="0.5", help="range (default 0.5)")
    sweep.add_argument("--alpha-equals-beta", action="store_true", help="sweep alpha = beta")
    _add_cv(sweep)
    sweep.add_argument("--tpr-floor", type=unit_interval, default=0.8)
    sweep.add_argument("--out", type=Path, metavar="FILE.h5", help="metrics as HDF5 grid arrays")
    _add_baselines(sweep)
    _add_search(sweep, 4)
    tune = commands.add_parser("tune", help="gradient tuning (optax) scored on a held-out split")
    tune.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    tune.add_argument("--k", type=positive_int, default=13)
    tune.add_argument("--objective", choices=choices(Objective), default="balanced_accuracy")
    tune.add_argument("--tpr-floor", type=unit_interval, default=0.8)
    tune.add_argument("--params", choices=choices(Parametrisation), default="abq")
    tune.add_argument("--holdout", type=unit_interval, default=0.2, help="held-out fraction")
    _add_cv(tune)
    tune.add_argument("--steps", type=positive_int, default=300)
    tune.add_argument("--learning-rate", type=positive_finite, default=0.05)
    _add_search(tune, 8)


def _files(commands) -> None:
    simulate = commands.add_parser("simulate", help="simulate the DNF controller to a dataset")
    simulate.add_argument("--swarm", help="116, 487, a robot count (lattice disc) or a CSV file")
    simulate.add_argument("--geometry", choices=("moons", "sdss"), default="moons")
    simulate.add_argument("--configs", type=positive_int, help="number of random configurations")
    _add_cv(simulate, iterations=False)
    simulate.add_argument("--plan", type=Path, help="simulate this plan's own targets instead")
    simulate.add_argument("--no-priority-layer", action="store_true")
    simulate.add_argument(
        "--order", choices=("sequential", "synchronous"), default="sequential",
        help="update order: the original's robot by robot (default), or all at once",
    )  # fmt: skip
    simulate.add_argument(
        "--precision", choices=("float32", "float64"),
        help="float64 (sequential order only, its default) agrees with the original best",
    )  # fmt: skip
    simulate.add_argument(
        "--engine", choices=("auto", "native", "jax"), default="auto",
        help="sequential float64: C++ on a CPU (auto, native) or JAX (jax, accelerators)",
    )  # fmt: skip
    simulate.add_argument("--chunk", type=positive_int, default=256, help="configs per write")
    simulate.add_argument("-o", "--output", required=True, type=Path)
    show = commands.add_parser("show", help="draw one configuration's focal plane")
    show.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    show.add_argument("--config", type=int, default=0)
    show.add_argument("-o", "--output", required=True, type=Path)
    show.add_argument("--dpi", type=dpi_int, default=150, help=f"at most {MAX_DPI}")
    train = commands.add_parser("train", help="train the learned predictor to a model file")
    train.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    train.add_argument("-o", "--output", required=True, type=Path, metavar="MODEL.h5")
    _add_cv(train, iterations=False)
    _add_epochs(train)
    merge = commands.add_parser("merge", help="append histories of the same layout")
    merge.add_argument("inputs", nargs="+", type=Path)
    merge.add_argument("-o", "--output", required=True, type=Path)


def build_parser(description: str) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="jaxknn", description=description)
    parser.add_argument("--version", action="version", version=f"jaxknn {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    info = commands.add_parser("info", help="describe a dataset")
    info.add_argument("data", nargs="?", type=Path, help=DATA_HELP)
    _evaluate_and_predict(commands)
    _sweep_and_tune(commands)
    _files(commands)
    for name, command in commands.choices.items():
        if name in RADIUS_COMMANDS:
            _add_radius(command)
        _add_common(command)
    return parser
