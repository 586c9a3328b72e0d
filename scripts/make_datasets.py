"""Produce the paper-scale datasets (116 and 487 MOONS robots, 10100 configurations each).

    python scripts/make_datasets.py [--out datasets] [--configs 10100] [--only 116|487]

Each file is written by ``jaxknn simulate`` into OUT (git ignores ``datasets/``). It is
resumable: an interrupted run leaves ``NAME.h5.partial`` and the same command continues it;
finished files are skipped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxknn.cli import main as jaxknn

SWARMS = ("116", "487")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("datasets"))
    parser.add_argument("--configs", type=int, default=10100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", choices=SWARMS)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for swarm in [args.only] if args.only else SWARMS:
        path = args.out / f"moons{swarm}_{args.configs}.h5"
        if path.exists():
            print(f"{path} exists, skipped")
            continue
        argv = [
            "simulate",
            "--swarm",
            swarm,
            "--geometry",
            "moons",
            "--configs",
            str(args.configs),
            "--seed",
            str(args.seed),
            "-o",
            str(path),
        ]
        code = jaxknn(argv)
        if code:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
