"""What ``jaxknn replan`` prints, writes as JSON and draws (rendering only: every number comes
computed by :mod:`jaxknn.replan`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxknn.report import tables

LEVELS = ("4", "3", "2", "1")  # priority levels, highest first (replan.state.PRIORITIES)


def _by_priority(targets: np.ndarray, reached: np.ndarray) -> dict:
    return {level: {"targets": int(t), "reached": int(r)}
            for level, t, r in zip(LEVELS, targets, reached, strict=True) if t}  # fmt: skip


def _side(outcomes, which: str) -> dict:
    targets = sum(o.targets for o in outcomes)
    reached = sum(getattr(o, which) for o in outcomes)
    robust = float(np.mean([getattr(o, f"robust_{which}") for o in outcomes]))
    count, total = int(reached.sum()), int(targets.sum())
    return {"count": count, "targets": total, "rate": count / total if total else None,
            "robust_rate": robust, "by_priority": _by_priority(targets, reached)}  # fmt: skip


def moves_json(outcomes) -> list[dict]:
    """Every move as JSON: its configuration, kind, robots, ``targets_of`` (whose input target
    each robot takes, -1 none) and parities."""
    return [{"config": c, "kind": m.kind, "robots": list(m.robots), "targets_of": list(m.sources),
             "parities": list(m.parities)}
            for c, o in enumerate(outcomes) for m in o.moves]  # fmt: skip


def replan_payload(result, plan_path: Path, output: Path, seconds: float) -> dict:
    """The JSON of a re-planning: before and after, the moves (robot ids; ``targets_of``: the
    robot whose input target each takes, -1 none), the work."""
    outcomes, options = result.outcomes, result.options
    return {
        "plan": str(plan_path),
        "output": str(output),
        "configurations": len(outcomes),
        "robots": result.plan.n_robots,
        "before": _side(outcomes, "before"),
        "after": _side(outcomes, "after"),
        "robust": {"jitter_mm": options.report_jitter_mm, "draws": options.report_draws},
        "moves": moves_json(outcomes),
        "per_config": [
            {
                "config": c,
                "before": int(o.before.sum()),
                "after": int(o.after.sum()),
                "targets": int(o.targets.sum()),
                "robust_before": o.robust_before,
                "robust_after": o.robust_after,
                "moves": len(o.moves),
                "rounds": o.rounds,
                "simulations": o.simulations,
                "local_simulations": o.local_simulations,
                "stopped": o.stopped,
                "seconds": o.seconds,
            }
            for c, o in enumerate(outcomes)
        ],  # fmt: skip
        "simulations": int(sum(o.simulations for o in outcomes)),
        "local_simulations": int(sum(o.local_simulations for o in outcomes)),
        "seconds": seconds,
    }


def print_replan(payload: dict) -> None:
    """The before / after table."""
    tables.console().print(_table(payload))
    kinds: dict[str, int] = {}
    for move in payload["moves"]:
        kinds[move["kind"]] = kinds.get(move["kind"], 0) + 1
    made = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())) or "none"
    tables.console().print(f"moves: {made}; wrote {payload['output']}")


def _table(payload: dict):
    table = tables._table(title=f"{payload['plan']}: targets reached, by the simulator")
    for name in ("", "before", "after", "robust before", "robust after"):
        table.add_column(name, justify="right")
    before, after = payload["before"], payload["after"]
    rows = [("all", before["count"], after["count"], before["targets"])]
    rows += [(f"priority {level}", before["by_priority"][level]["reached"],
              after["by_priority"][level]["reached"], before["by_priority"][level]["targets"])
             for level in LEVELS if level in before["by_priority"]]  # fmt: skip
    for name, b, a, total in rows:
        robust = [f"{100 * before['robust_rate']:.2f} %", f"{100 * after['robust_rate']:.2f} %"]
        table.add_row(name, f"{b} / {total} ({100 * b / total:.2f} %)",
                      f"{a} / {total} ({100 * a / total:.2f} %)",
                      *(robust if name == "all" else ["", ""]))  # fmt: skip
    return table


def _panel(ax, plan, c: int, hits: np.ndarray, moved: list[int], title: str) -> None:
    from jaxknn.report.figures import BAD_COLOUR, OFF_COLOUR, OK_COLOUR

    centers, targets, held = plan.centers, plan.targets[c], plan.assigned[c]
    colours = np.where(~held, OFF_COLOUR, np.where(hits, OK_COLOUR, BAD_COLOUR))
    for k in np.flatnonzero(held):
        ax.plot(*np.stack([centers[k], targets[k]], 1), lw=0.8, color=colours[k])
    ax.scatter(*centers.T, s=14, c=colours, zorder=3)
    if moved:
        ax.scatter(*centers[moved].T, s=90, facecolors="none", edgecolors="#1f4e9a", lw=1.2,
                   zorder=4, label="moved")  # fmt: skip
        ax.legend(loc="upper right", fontsize=8)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (mm)")


def replan_figure(before, after, c: int, hits: tuple, moved: list[int]):
    """Configuration ``c`` before and after, side by side: each robot joined to its target,
    green where reached, red where missed, grey idle; the moved robots ringed."""
    from jaxknn.report.figures import _pyplot

    fig, axes = _pyplot().subplots(1, 2, figsize=(13, 6.5), sharex=True, sharey=True)
    for ax, plan, h, name in zip(axes, (before, after), hits, ("before", "after"), strict=True):
        reached, targets = int((h & plan.assigned[c]).sum()), int(plan.assigned[c].sum())
        _panel(ax, plan, c, h, moved if name == "after" else [],
               f"{name}: {reached} of {targets} targets reached")  # fmt: skip
    axes[0].set_ylabel("y (mm)")
    fig.suptitle(f"configuration {c}: {len(moved)} robots moved")
    fig.tight_layout()
    return fig


def replan_figures(directory: Path, before, after, result) -> list[Path]:
    """The before / after figure of the first 8 configurations, as PNG files in
    ``directory``."""
    from jaxknn.report.figures import save

    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for c, outcome in enumerate(result.outcomes[:8]):
        moved = sorted({r for m in outcome.moves for r in m.robots})
        fig = replan_figure(before, after, c, (outcome.hits_before, outcome.hits_after), moved)
        path = directory / f"replan_config{c}.png"
        save(fig, path)
        written.append(path)
    return written
