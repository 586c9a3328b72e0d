"""What fresh memory costs on this machine: NumPy's huge-page advice, and the page cache.

    python bench/fresh_memory.py [--mb 400] [--pause 5] [--repeats 3]

Each measurement runs in a new process after ``--pause`` seconds of quiet (after which fresh
memory is slow here, bench/RESULTS.md), and prints a markdown table:
(a) allocating and first touching an ``--mb`` float64 NumPy array with NumPy's huge-page advice
on and off (``NUMPY_MADVISE_HUGEPAGE``, what ``jaxknn`` turns off); (b) writing ``--mb`` of
HDF5 arrays into the page cache (timed before and after an fsync at the end), against
``jaxknn.io.hdf5_output.atomic_hdf5`` (streamed to disk every 32 MiB). The medians of
``--repeats`` runs, in seconds.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

TOUCH = """
import time, numpy as np
start = time.perf_counter()
np.ones({mb} << 17)  # float64: 2**17 per MB
print(time.perf_counter() - start)
"""

WRITE = """
import os, sys, time, numpy as np, h5py
sys.path.insert(0, {root!r})
from jaxknn.io.atomic import sync_file
from jaxknn.io.hdf5_output import atomic_hdf5
block = np.random.default_rng(0).random(1 << 21)  # 16 MiB
path = {path!r}
start = time.perf_counter()
if {streamed}:
    with atomic_hdf5(path) as (handle, wrote):
        for i in range({mb} // 16):
            handle[f"a{{i}}"] = block
            wrote(block.nbytes)
else:
    with h5py.File(path, "w") as handle:
        for i in range({mb} // 16):
            handle[f"a{{i}}"] = block
    cached = time.perf_counter() - start
    sync_file(path)
    print(cached)
print(time.perf_counter() - start)
os.remove(path)
"""


def _seconds(code: str, env: dict, pause: float) -> list[float]:
    """The times ``code`` prints, one per line, run in a new process after ``pause``."""
    time.sleep(pause)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench/fresh_memory.py: a measurement failed:\n{done.stderr}")
    return [float(line) for line in done.stdout.split()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=int, default=400)
    parser.add_argument("--pause", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    base = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    cases = {}
    with tempfile.TemporaryDirectory() as scratch:
        path = str(Path(scratch) / "w.h5")
        for _ in range(args.repeats):  # interleaved: a change of load hits every case alike
            for advice in ("1", "0"):
                env = {**base, "NUMPY_MADVISE_HUGEPAGE": advice}
                key = f"first touch of a {args.mb} MB array, huge-page advice {advice}"
                cases.setdefault(key, []).extend(
                    _seconds(TOUCH.format(mb=args.mb), env, args.pause)
                )
            size = f"write {args.mb // 16 * 16} MB of HDF5"
            plain = WRITE.format(root=str(ROOT), path=path, mb=args.mb, streamed=False)
            cached, synced = _seconds(plain, base, args.pause)
            cases.setdefault(f"{size} into the page cache (no fsync)", []).append(cached)
            cases.setdefault(f"{size} into the page cache, then fsync", []).append(synced)
            streamed = WRITE.format(root=str(ROOT), path=path, mb=args.mb, streamed=True)
            cases.setdefault(f"{size} streamed (atomic_hdf5)", []).extend(
                _seconds(streamed, base, args.pause)
            )
    print(
        f"`python bench/fresh_memory.py --mb {args.mb} --pause {args.pause:g} --repeats "
        f"{args.repeats}` on {platform.machine()}, {os.cpu_count()} cores, "
        f"{time.strftime('%Y-%m-%d %H:%M')}; each run a new process after a {args.pause:g} s "
        "pause.\n"
    )
    print("| case | median (s) | runs (s) |\n| --- | --- | --- |")
    for key, runs in cases.items():
        listed = ", ".join(f"{r:.2f}" for r in runs)
        print(f"| {key} | {statistics.median(runs):.2f} | {listed} |")


if __name__ == "__main__":
    main()
