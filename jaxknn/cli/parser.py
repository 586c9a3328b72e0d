"""The command line's grammar: argument types, and the parser of every command (no JAX is
imported here, so ``--help`` is quick and the device count can still be set).

Each command is declared by its help line and its options, in order: an option is the
arguments of ``add_argument``, a list is a group of them, a :class:`OneOf` a required choice
of one. Every command also takes :data:`COMMON`, those with neighbourhoods :data:`RADIUS`."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from jaxknn import __version__, limits
from jaxknn.options import (
    BaselineLevel,
    MoveKind,
    Objective,
    Parametrisation,
    PredictorKind,
    choices,
)

EXIT_USAGE = 2
SEED_RANGE = (-(2**63), 2**63 - 1)  # what jax.random.key takes


class _Shipped:
    """``info --model`` given no file (argparse converts a str ``const``; this one stays)."""

    def __repr__(self) -> str:
        return "the shipped model"


SHIPPED = _Shipped()
MAX_DPI = 1200
DEFAULT_EPOCHS = 30  # TrainConfig().epochs, kept here so that parsing imports no JAX (tested)
DEFAULT_MAX_STEPS = 12000  # TrainConfig().max_steps (tested)
MAX_ROUNDS = 4  # message-passing rounds `train` offers (the shipped model has two)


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
non_negative = _checked(float, "a finite number >= 0", lambda v: math.isfinite(v) and v >= 0)
unit_interval = _checked(float, "a number in [0, 1]", lambda v: 0.0 <= v <= 1.0)
seed_int = _checked(int, "an integer in the 64-bit range of a seed",
                    lambda v: SEED_RANGE[0] <= v <= SEED_RANGE[1])  # fmt: skip
move_list = _checked(lambda text: tuple(m.strip() for m in text.split(",") if m.strip()),
                     f"move kinds among {', '.join(choices(MoveKind))}, comma-separated",
                     lambda v: bool(v) and set(v) <= set(choices(MoveKind)))  # fmt: skip
dpi_int = _checked(int, f"1 to {MAX_DPI} dots per inch", lambda v: 1 <= v <= MAX_DPI)


def option(*flags: str, **settings) -> tuple:
    """One option: the arguments of ``add_argument``."""
    return flags, settings


class OneOf(list):
    """Options of which a command takes exactly one."""

    required = True


class AtMostOne(OneOf):
    """Options of which a command takes one or none."""

    required = False


DATA = option("data", nargs="?", type=Path, help="dataset (default: the embedded one)")
OUTPUT = option("-o", "--output", required=True, type=Path)
OVERWRITE = option("--overwrite", action="store_true", help="replace an existing output file")
K = option("--k", type=positive_int, default=13, help="neighbours (default 13)")
SEED = option("--seed", type=seed_int, default=0)
CV = [option("--iterations", type=positive_int, default=15),
      option("--test-size", type=positive_int, default=51), SEED]  # fmt: skip
TPR_FLOOR = option("--tpr-floor", type=unit_interval, default=0.8)
SETTING = [
    K,
    option("--alpha", type=positive_finite, default=1.0, help="total corrector"),
    option("--beta", type=positive_finite, default=1.0, help="partial corrector"),
    option("--q", type=unit_interval, default=0.5, help="decision threshold"),
]


def search(chunk: int) -> list:
    """The search flags, ``chunk`` test configurations per step by default."""
    return [option("--global-distance", action="store_true", help="the paper's unlocalised Delta"),
            option("--float64", action="store_true", help="compute in float64"),
            option("--chunk", type=positive_int, default=chunk,
                   help="test configurations per step")]  # fmt: skip


BASELINES = [
    option("--plots", type=Path, metavar="DIR", help="write PNG figures here"),
    # (before --baselines: it skipped the global distance, now the default)
    option("--no-baselines", action="store_true", help=argparse.SUPPRESS),
    option("--baselines", choices=choices(BaselineLevel), default="cheap",
           help="cheap (default): always converges and the training rate, from label counts; all: "
           "also the paper's global distance (a second full search); none"),
]  # fmt: skip
EPOCHS = option("--epochs", type=positive_int, default=DEFAULT_EPOCHS,
                help=f"most training epochs (early stopping on a validation split; default "
                f"{DEFAULT_EPOCHS})")  # fmt: skip
RADIUS = option("--radius-factor", type=positive_finite, default=1.5,
                help="neighbours are closer than this many pitches (default 1.5)")  # fmt: skip
COMMON = [
    option("--json", type=Path, metavar="FILE", help="also write the results as JSON"),
    option("--quiet", action="store_true", help="print nothing but errors"),
    option("--memory-limit", type=positive_finite, metavar="GB",
           help=f"refuse work estimated to need more (default {limits.DEFAULT_SHARE:.0%}% of "
           "memory)"),
]  # fmt: skip

COMMANDS = {
    "info": ("describe a dataset, or a model file", [DATA, RADIUS,
        option("--model", nargs="?", type=Path, const=SHIPPED, metavar="MODEL.h5",
               help="describe this model file (no file: the shipped one) instead")]),
    "evaluate": ("Monte Carlo cross-validation", [DATA, SETTING, CV, search(8), BASELINES,
        option("--predictor", choices=choices(PredictorKind), default="knn",
               help="learned: also train the learned predictor on every split, beside the k-NN"),
        EPOCHS, RADIUS]),
    "predict": ("predict a plan by the shipped model, a model file or a history", [
        AtMostOne([option("--history", type=Path, help="labelled history (the k-NN)"),
                   option("--model", type=Path, help="model file of `jaxknn train` (default, "
                          "without --history: the shipped MOONS-geometry model)")]),
        option("--plan", required=True, type=Path), SETTING, search(8),
        option("--plot", type=Path, metavar="FILE", help="focal-plane map (PNG)"),
        option("--min-rate", type=unit_interval, help="worth executing at this rate"),
        option("--min-priority", type=int, choices=(1, 2, 3, 4), help="count only priority >= P"),
        RADIUS]),
    "sweep": ("grid over k, alpha, beta, q from one search", [DATA,
        option("--k", default="1:64", help="range a:b[:step], b included (default 1:64)"),
        option("--alpha", default="1", help="range (default 1)"),
        option("--beta", help="range (default 1)"),
        option("--q", default="0.5", help="range (default 0.5)"),
        option("--alpha-equals-beta", action="store_true", help="sweep alpha = beta"),
        CV, TPR_FLOOR,
        option("--out", type=Path, metavar="FILE.h5", help="metrics as HDF5 grid arrays"),
        OVERWRITE,
        BASELINES, search(4), RADIUS]),
    "tune": ("gradient tuning (optax) scored on a held-out split", [DATA, K,
        option("--objective", choices=choices(Objective), default="balanced_accuracy"), TPR_FLOOR,
        option("--params", choices=choices(Parametrisation), default="abq"),
        option("--holdout", type=unit_interval, default=0.2, help="held-out fraction"), CV,
        option("--steps", type=positive_int, default=300),
        option("--learning-rate", type=positive_finite, default=0.05),
        search(8), RADIUS]),
    "simulate": ("simulate the DNF controller to a dataset", [
        option("--swarm", help="116, 487, a robot count (lattice disc) or a CSV file"),
        option("--geometry", choices=("moons", "sdss"), default="moons"),
        option("--configs", type=positive_int, help="number of random configurations"), SEED,
        option("--plan", type=Path, help="simulate this plan's own targets instead"),
        option("--no-priority-layer", action="store_true"),
        option("--order", choices=("sequential", "synchronous"), default="sequential",
               help="update order: the original's robot by robot (default), or all at once"),
        option("--precision", choices=("float32", "float64"),
               help="float64 (sequential order only, its default) agrees with the original best"),
        option("--engine", choices=("auto", "native", "jax"), default="auto",
               help="sequential float64: C++ on a CPU (auto, native) or JAX (jax, accelerators)"),
        option("--chunk", type=positive_int, default=256, help="configs per write"), OUTPUT,
        OVERWRITE]),
    "show": ("draw one configuration's focal plane", [DATA,
        option("--config", type=int, default=0), OUTPUT,
        option("--dpi", type=dpi_int, default=150, help=f"at most {MAX_DPI}")]),
    "train": ("train the learned predictor to a model file", [
        option("data", nargs="*", type=Path,
               help="datasets of one geometry, any layouts (default: the embedded one)"),
        option("-o", "--output", required=True, type=Path, metavar="MODEL.h5"), SEED, EPOCHS,
        option("--max-steps", type=positive_int, default=DEFAULT_MAX_STEPS,
               help=f"most optimiser steps (default {DEFAULT_MAX_STEPS})"),
        option("--rounds", type=int, choices=range(1, MAX_ROUNDS + 1), default=1,
               help="rounds of message passing: each reaches one more ring of robots (default "
               "1; the shipped model has 2)"),
        OVERWRITE]),
    "replan": ("re-plan a plan's assignment so that more targets are reached", [
        option("plan", type=Path, help="plan (jaxknn.swarm/1; labels are not needed)"),
        option("-o", "--output", required=True, type=Path, metavar="NEW.h5"),
        option("--model", type=Path, help="model file of `jaxknn train`: rank moves by it"),
        option("--budget", type=positive_finite, metavar="SECONDS",
               help="search seconds per configuration (default: 0.013 per robot)"),
        option("--moves", type=move_list, default=("swap", "flip", "handoff", "cycle"),
               help="move kinds, comma-separated: swap, flip, handoff, cycle, park"),
        option("--allow-park", action="store_true",
               help="also drop targets (lowest priority first) where that reaches more"),
        option("--robust", type=non_negative, default=0.01, metavar="EPS_MM",
               help="search on the plan and copies jittered by EPS_MM per axis (default "
               "0.01; 0: the exact plan alone)"),
        option("--draws", type=positive_int, default=3, help="jittered copies (default 3)"),
        option("--ranker", choices=("local", "none"), default="local",
               help="order of the moves tried: a local simulation (default) or none "
               "(--model ranks by the model)"),
        SEED,
        option("--plot", dest="plots", type=Path, metavar="DIR",
               help="before / after figures (PNG) here"),
        OVERWRITE]),
    "merge": ("append histories of the same layout",
              [option("inputs", nargs="+", type=Path), OUTPUT, OVERWRITE]),
}  # fmt: skip


def _add(parser, entries: list) -> None:
    for entry in entries:
        if isinstance(entry, OneOf):
            _add(parser.add_mutually_exclusive_group(required=entry.required), entry)
        elif isinstance(entry, list):
            _add(parser, entry)
        else:
            parser.add_argument(*entry[0], **entry[1])


def build_parser(description: str) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="jaxknn", description=description)
    parser.add_argument("--version", action="version", version=f"jaxknn {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for name, (help_text, entries) in COMMANDS.items():
        _add(commands.add_parser(name, help=help_text), [*entries, COMMON])
    return parser
