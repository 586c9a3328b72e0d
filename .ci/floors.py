#!/usr/bin/env python3
"""Constraints that pin every declared floor of pyproject.toml: each ``NAME>=X`` of the
dependencies and of every extra becomes ``NAME==X``, so the floors tested are the floors declared.

    python3 .ci/floors.py [-o constraints.txt]    # default: stdout

A dependency without a ``>=`` floor is an error (every floor must be declared, and tested).
A name in several places (an extra repeating a dependency) keeps its highest floor.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import tomllib

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"
REQUIREMENT = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*([^;]*)(;.*)?$")


def _version_key(version: str) -> tuple:
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"[.]", version))


def floors(pyproject: Path = PYPROJECT) -> dict[str, str]:
    project = tomllib.loads(pyproject.read_text())["project"]
    requirements = list(project.get("dependencies", []))
    for extra in project.get("optional-dependencies", {}).values():
        requirements += extra
    found: dict[str, str] = {}
    for requirement in requirements:
        match = REQUIREMENT.match(requirement)
        if match is None:
            raise SystemExit(f"floors: cannot read the requirement {requirement!r}")
        name = re.sub(r"[-_.]+", "-", match.group(1)).lower()
        marker = match.group(4)
        lower = [s.strip()[2:].strip() for s in match.group(3).split(",") if s.strip()[:2] == ">="]
        if len(lower) != 1 or marker:
            raise SystemExit(f"floors: {requirement!r} needs exactly one '>=' floor, no marker")
        if name not in found or _version_key(lower[0]) > _version_key(found[name]):
            found[name] = lower[0]
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, help="constraints file (default: stdout)")
    args = parser.parse_args(argv)
    text = "".join(f"{name}=={version}\n" for name, version in sorted(floors().items()))
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
