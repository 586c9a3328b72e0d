"""Memory estimates made before the work starts, held to a limit (``--memory-limit GB``).

The default limit is :data:`DEFAULT_SHARE` of the machine's memory (the smaller of the physical
memory and a cgroup limit, where one is set). Estimates are deliberately rough upper bounds of
the arrays a command keeps at once; a command whose estimate exceeds the limit is refused with
both numbers, before it allocates anything.
"""

from __future__ import annotations

import os
from pathlib import Path

GB = 1e9
DEFAULT_SHARE = 0.8
FALLBACK_BYTES = 8 * 2**30  # where the machine's memory cannot be read
_CGROUP_FILES = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")
_configured: int | None = None


class ResourceError(ValueError):
    """Work whose memory estimate exceeds the limit."""


def physical_memory() -> int | None:
    """The machine's physical memory in bytes (``os.sysconf``), or None where unknown."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return None


def cgroup_memory() -> int | None:
    """A cgroup memory limit in bytes (v2 or v1), or None where there is none."""
    for name in _CGROUP_FILES:
        try:
            text = Path(name).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:
            return int(text)
    return None


def default_limit() -> int:
    """``DEFAULT_SHARE`` of the machine's memory (physical, or a smaller cgroup limit)."""
    known = [m for m in (physical_memory(), cgroup_memory()) if m]
    return int(DEFAULT_SHARE * min(known)) if known else FALLBACK_BYTES


def set_limit(gigabytes: float | None) -> None:
    """Use ``gigabytes`` (the ``--memory-limit`` flag) from now on; None restores the default."""
    global _configured
    _configured = None if gigabytes is None else int(gigabytes * GB)


def memory_limit() -> int:
    """The limit in bytes: the configured one, else :func:`default_limit`."""
    return default_limit() if _configured is None else _configured


def describe(nbytes: float) -> str:
    """Bytes as GB for messages: ``12.3 GB``, ``4.1e+05 GB``."""
    value = nbytes / GB
    return f"{value:.3g} GB" if value < 1e5 else f"{value:.2g} GB"


def check(what: str, estimate: float) -> None:
    """Refuse (:class:`ResourceError`) work whose estimate exceeds the memory limit."""
    limit = memory_limit()
    if estimate > limit:
        raise ResourceError(
            f"{what} needs about {describe(estimate)} of memory, over the limit of "
            f"{describe(limit)} (set with --memory-limit GB)"
        )


def search_bytes(n_train: int, n_robots: int, chunk: int, itemsize: int) -> float:
    """Working memory of one chunk of searches: a few (n, N) arrays per job (XLA path)."""
    return 6.0 * chunk * n_robots * n_train * itemsize


def splits_bytes(iterations: int, n_configs: int) -> float:
    """Making Monte Carlo splits: per iteration and row its random bits, their sort and the
    training mask."""
    return 16.0 * iterations * n_configs


def dataset_bytes(n_configs: int, n_robots: int, itemsize: int) -> float:
    """A history in memory: targets and labels on the host and on the device."""
    return 2.0 * n_configs * n_robots * (2 * itemsize + 4)


def cross_validation_bytes(
    n_configs: int,
    n_robots: int,
    iterations: int,
    test_size: int,
    chunk: int,
    itemsize: int,
    runs: int = 1,
) -> float:
    """``runs`` cross-validations (the method and its global-distance baseline): splits
    (I, N) and, per job and robot, its targets, Gamma, decision, truth and metric temporaries."""
    jobs = float(iterations) * test_size
    splits = float(iterations) * (n_configs * 10 + n_robots * itemsize)
    per_job = n_robots * (4 * itemsize + 24)
    return (
        dataset_bytes(n_configs, n_robots, itemsize)
        + splits
        + runs * jobs * per_job
        + search_bytes(n_configs, n_robots, chunk, itemsize)
    )


def sweep_bytes(
    n_configs: int,
    n_robots: int,
    iterations: int,
    test_size: int,
    chunk: int,
    itemsize: int,
    grid_shape: tuple[int, ...],
    correctors: int,
    groups: int,
    records: int,
) -> float:
    """A sweep: its histograms (int32) and suffix counts (int64) per iteration and group, the
    per-iteration confusion and metric arrays over the whole grid (float64), the JSON records,
    and a cross-validation's worth for the baselines."""
    k_count, q_count = grid_shape[0], grid_shape[-1]
    histogram = float(iterations) * k_count * correctors * groups * 2 * (q_count + 1)
    points = 1.0
    for size in grid_shape:
        points *= size
    grid = float(iterations) * points * 8 * 16 + points * 8 * 40
    return (
        histogram * (4 + 4 * 8)
        + grid
        + records * 6000.0
        + cross_validation_bytes(n_configs, n_robots, iterations, test_size, chunk, itemsize, 2)
    )


def tuning_bytes(
    n_configs: int,
    n_robots: int,
    iterations: int,
    test_size: int,
    chunk: int,
    itemsize: int,
    members: int,
) -> float:
    """Tuning: the label counts (J, n, M) of every job, their gradients, and the grid sweep."""
    jobs = float(iterations) * test_size
    counts = jobs * n_robots * members * itemsize * 8
    return counts + cross_validation_bytes(
        n_configs, n_robots, iterations, test_size, chunk, itemsize
    )


def simulation_bytes(chunk: int, n_robots: int) -> float:
    """A simulation chunk: its targets, trajectories' state and results per configuration and
    robot (a generous few kilobytes each), and the robots' pairwise neighbourhood arrays."""
    return float(chunk) * n_robots * 4096 + float(n_robots) * 64 * 64


def prediction_bytes(
    n_history: int, n_plan: int, n_robots: int, chunk: int, itemsize: int
) -> float:
    """Predicting a plan: Gamma and decisions per plan configuration and robot, their JSON
    lists (Python objects, about 100 bytes an entry), and the history."""
    return (
        dataset_bytes(n_history, n_robots, itemsize)
        + float(n_plan) * n_robots * (3 * itemsize + 200)
        + search_bytes(n_history, n_robots, chunk, itemsize)
    )
