"""Confusion counts and rates (algorithm.md §9-10), pooled, across iterations and by group.

Converged (1) is the positive class. Only counted robots (assigned ones) enter any metric. A rate
whose denominator is 0 is undefined: ``None`` here, ``null`` in JSON.

Every block of metrics has one layout::

    {"pooled": {...}, "mean": {...}, "std": {...}, "by_neighbour_count": {"6": {...}, ...}}

``pooled`` sums the confusion counts of all iterations before taking rates; ``mean`` and ``std``
(sample standard deviation, ddof = 1) are taken across iterations over the iterations where a
rate is defined; ``by_neighbour_count`` holds, for robots with c neighbours, the pooled counts and
rates of the group, plus ``robots`` (how many) and ``robot_mean``: the paper's per-robot rates
averaged over the robots of the group.
"""

from __future__ import annotations

import math

import numpy as np

COUNT_NAMES = ("tp", "fp", "tn", "fn")
MIN_RATES = (0.5, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)
CALIBRATION_BINS = 10
RATE_NAMES = ("tpr", "fpr", "tnr", "fnr", "balanced_accuracy", "precision", "f1")
METRIC_NAMES = COUNT_NAMES + RATE_NAMES


def confusion_counts(
    prediction: np.ndarray, truth: np.ndarray, counted: np.ndarray, axis=None
) -> dict[str, np.ndarray]:
    """TP, FP, TN, FN summed over ``axis`` of boolean arrays of one shape."""
    prediction, truth, counted = (np.asarray(a, bool) for a in (prediction, truth, counted))
    return {
        "tp": np.sum(prediction & truth & counted, axis=axis),
        "fp": np.sum(prediction & ~truth & counted, axis=axis),
        "tn": np.sum(~prediction & ~truth & counted, axis=axis),
        "fn": np.sum(~prediction & truth & counted, axis=axis),
    }


def rate_formulas(tp, fp, tn, fn, ratio, average=lambda a, b: (a + b) / 2) -> dict:
    """The seven rates, defined once: TPR = TP/(TP+FN), FPR = FP/(FP+TN), TNR, FNR, balanced
    accuracy (TPR+TNR)/2, precision TP/(TP+FP), F1 = 2TP/(2TP+FP+FN). ``ratio(numerator,
    denominator)`` says what a quotient is (None, NaN or a clamped one where the denominator is
    0) and ``average`` how two rates are averaged."""
    tpr, tnr = ratio(tp, tp + fn), ratio(tn, tn + fp)
    return {
        "tpr": tpr,
        "fpr": ratio(fp, fp + tn),
        "tnr": tnr,
        "fnr": ratio(fn, fn + tp),
        "balanced_accuracy": average(tpr, tnr),
        "precision": ratio(tp, tp + fp),
        "f1": ratio(2 * tp, 2 * tp + fp + fn),
    }


def _ratio(numerator: float, denominator: float) -> float | None:
    return None if denominator == 0 else numerator / denominator


def _average(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else (a + b) / 2


def rates(tp: float, fp: float, tn: float, fn: float) -> dict[str, float | None]:
    """The rates of :func:`rate_formulas` as numbers; None where a denominator is 0."""
    return rate_formulas(tp, fp, tn, fn, _ratio, _average)


def counts_and_rates(counts: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    """One flat record of the four counts and the seven rates."""
    values = {name: int(counts[name]) for name in COUNT_NAMES}
    return {**values, **rates(*(values[name] for name in COUNT_NAMES))}


def mean_std(records: list[dict]) -> tuple[dict, dict]:
    """Mean and sample std (ddof = 1) of each metric over per-iteration records (None-aware)."""
    mean, std = {}, {}
    for name in METRIC_NAMES:
        values = [r[name] for r in records if r[name] is not None]
        mean[name] = float(np.mean(values)) if values else None
        std[name] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return mean, std


def metric_block(
    prediction: np.ndarray,
    truth: np.ndarray,
    counted: np.ndarray,
    neighbour_count: np.ndarray,
) -> dict:
    """The shared metrics layout from ``(I, S, n)`` predictions of I iterations."""
    per_iteration = confusion_counts(prediction, truth, counted, axis=(1, 2))
    iteration_records = [
        counts_and_rates({name: per_iteration[name][r] for name in COUNT_NAMES})
        for r in range(prediction.shape[0])
    ]
    mean, std = mean_std(iteration_records)
    per_robot = confusion_counts(prediction, truth, counted, axis=(0, 1))
    robot_records = [
        rates(*(per_robot[name][j] for name in COUNT_NAMES)) for j in range(prediction.shape[2])
    ]
    by_count = {}
    for count in np.unique(neighbour_count):
        robots = np.flatnonzero(neighbour_count == count)
        group = {name: per_robot[name][robots].sum() for name in COUNT_NAMES}
        robot_mean = {}
        for name in RATE_NAMES:
            values = [robot_records[j][name] for j in robots if robot_records[j][name] is not None]
            robot_mean[name] = float(np.mean(values)) if values else None
        by_count[str(int(count))] = {
            **counts_and_rates(group),
            "robots": int(len(robots)),
            "robot_mean": robot_mean,
        }
    pooled = counts_and_rates({name: per_iteration[name].sum() for name in COUNT_NAMES})
    return {"pooled": pooled, "mean": mean, "std": std, "by_neighbour_count": by_count}


def rate_summary(prediction: np.ndarray, gamma: np.ndarray, counted: np.ndarray) -> tuple:
    """Per configuration (rows of ``(T, n)``): predicted_rate = mean y and expected_rate =
    mean Gamma over the counted robots (algorithm.md §10); None for a row with none counted."""
    counted = np.asarray(counted, bool)
    number = counted.sum(axis=-1)
    predicted = np.sum(np.asarray(prediction, bool) & counted, axis=-1)
    expected = np.sum(np.where(counted, gamma, 0.0), axis=-1)
    to_list = [None if c == 0 else float(p / c) for p, c in zip(predicted, number, strict=True)]
    expected_list = [
        None if c == 0 else float(e / c) for e, c in zip(expected, number, strict=True)
    ]
    return to_list, expected_list


def observation_summary(
    prediction: np.ndarray, gamma: np.ndarray, truth: np.ndarray, counted: np.ndarray
) -> dict:
    """Observation-level decision quality over configurations (rows of ``(T, n)``): mean
    absolute error and Pearson correlation of predicted against true convergence rate, how
    often "predicted rate >= R" equals "true rate >= R" for R in ``MIN_RATES``, and the
    calibration of Gamma in ``CALIBRATION_BINS`` equal bins over [0, 1]."""
    predicted, expected = rate_summary(prediction, gamma, counted)
    true_rate, _ = rate_summary(truth, truth.astype(float), counted)
    rows = [i for i, v in enumerate(true_rate) if v is not None]
    p = np.array([predicted[i] for i in rows])
    e = np.array([expected[i] for i in rows])
    t = np.array([true_rate[i] for i in rows])

    def correlation(a: np.ndarray, b: np.ndarray) -> float | None:
        if len(a) < 2 or np.std(a) == 0 or np.std(b) == 0:
            return None
        value = float(np.corrcoef(a, b)[0, 1])
        return None if math.isnan(value) else value

    counted_bool = np.asarray(counted, bool)
    decisions = {}
    for minimum in MIN_RATES:
        right = [(predicted[i] >= minimum) == (true_rate[i] >= minimum) for i in rows]
        decisions[f"{minimum:.2f}"] = float(np.mean(right)) if rows else None
    edges = np.linspace(0.0, 1.0, CALIBRATION_BINS + 1)
    flat_gamma = np.asarray(gamma, float)[counted_bool]
    flat_truth = np.asarray(truth, bool)[counted_bool]
    which = np.clip(np.digitize(flat_gamma, edges[1:-1]), 0, CALIBRATION_BINS - 1)
    bin_counts = np.bincount(which, minlength=CALIBRATION_BINS)
    bin_hits = np.bincount(which, weights=flat_truth, minlength=CALIBRATION_BINS)
    return {
        "expected_calibration_error": calibration_error(flat_gamma, flat_truth),
        "configurations": len(rows),
        "predicted_rate": [predicted[i] for i in rows],
        "true_rate": [true_rate[i] for i in rows],
        "min_rate_decision_accuracy": decisions,
        "calibration": {
            "bin_edges": edges.tolist(),
            "robots": bin_counts.astype(int).tolist(),
            "observed_rate": [
                None if c == 0 else float(h / c) for h, c in zip(bin_hits, bin_counts, strict=True)
            ],
        },
        "true_rate_mean": float(t.mean()) if len(t) else None,
        "predicted_rate_mae": float(np.abs(p - t).mean()) if len(t) else None,
        "predicted_rate_correlation": correlation(p, t),
        "expected_rate_mae": float(np.abs(e - t).mean()) if len(t) else None,
        "expected_rate_correlation": correlation(e, t),
    }


def calibration_error(gamma: np.ndarray, truth: np.ndarray, bins: int = CALIBRATION_BINS):
    """Expected calibration error over equal bins of [0, 1]:
    ECE = sum_b (n_b / n) |mean(truth in b) - mean(Gamma in b)|; None without robots."""
    gamma, truth = np.asarray(gamma, float).ravel(), np.asarray(truth, float).ravel()
    if gamma.size == 0:
        return None
    which = np.clip(np.digitize(gamma, np.linspace(0.0, 1.0, bins + 1)[1:-1]), 0, bins - 1)
    gap = np.bincount(which, weights=truth - gamma, minlength=bins)
    return float(np.sum(np.abs(gap)) / gamma.size)


def rate_arrays(tp, fp, tn, fn, xp=np) -> dict:
    """The rates of :func:`rate_formulas` elementwise over count arrays; NaN where undefined
    (denominator 0). ``xp`` is the array module (NumPy, or ``jax.numpy`` inside a jitted
    program)."""
    tp, fp, tn, fn = (xp.asarray(a, dtype=xp.float64) for a in (tp, fp, tn, fn))

    def ratio(numerator, denominator):
        return xp.where(
            denominator > 0, numerator / xp.where(denominator > 0, denominator, 1), xp.nan
        )

    return rate_formulas(tp, fp, tn, fn, ratio)


def roc_auc(fpr, tpr) -> float:
    """The area under an ROC curve traced by points (fpr, tpr): the trapezoid rule over the
    points in order of fpr (stable) plus the (0, 0) and (1, 1) corners."""
    fpr, tpr = np.asarray(fpr, float), np.asarray(tpr, float)
    order = np.argsort(fpr, kind="stable")
    xs = np.concatenate([[0.0], fpr[order], [1.0]])
    ys = np.concatenate([[0.0], tpr[order], [1.0]])
    return float(np.sum(np.diff(xs) * (ys[1:] + ys[:-1]) / 2))


def grid_metrics_traced(per_iteration: dict, spread: bool = True) -> dict:
    """From counts over (I, *grid): pooled counts and rates, and (with ``spread``) mean / std
    across iterations (NaN-aware, ddof = 1, NaN with fewer than two defined values), each over
    the grid. Traceable: run it inside a jitted program (see
    ``jaxknn.experiments.sweep.grid_metrics``)."""
    import jax.numpy as jnp

    pooled_counts = {name: jnp.sum(per_iteration[name], axis=0) for name in COUNT_NAMES}
    pooled = {**pooled_counts, **rate_arrays(*(pooled_counts[n] for n in COUNT_NAMES), xp=jnp)}
    if not spread:
        return {"pooled": pooled}
    values = {
        **{name: per_iteration[name].astype(jnp.float64) for name in COUNT_NAMES},
        **rate_arrays(*(per_iteration[n] for n in COUNT_NAMES), xp=jnp),
    }
    mean, std = {}, {}
    for name, array in values.items():
        defined = jnp.sum(~jnp.isnan(array), axis=0)
        mean[name] = jnp.where(
            defined > 0, jnp.nansum(array, axis=0) / jnp.maximum(defined, 1), jnp.nan
        )
        squares = jnp.nansum((array - mean[name]) ** 2, axis=0)
        std[name] = jnp.where(defined > 1, jnp.sqrt(squares / jnp.maximum(defined - 1, 1)), jnp.nan)
    return {"pooled": pooled, "mean": mean, "std": std}


def as_json_number(value) -> float | int | None:
    """A NumPy scalar as a JSON number, NaN as None."""
    value = value.item() if hasattr(value, "item") else value
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def roc_by_threshold(gamma, truth, counted, thresholds) -> tuple[list, list]:
    """(FPR, TPR) of the decision 1[Gamma > q] at each threshold q, pooled over the counted
    entries (NaN where a class is absent)."""
    counted = np.asarray(counted, bool)
    gamma, truth = np.asarray(gamma)[counted], np.asarray(truth, bool)[counted]
    tpr = [np.mean(gamma[truth] > q) if truth.any() else np.nan for q in thresholds]
    fpr = [np.mean(gamma[~truth] > q) if (~truth).any() else np.nan for q in thresholds]
    return fpr, tpr


def per_robot_rates(prediction, truth, counted) -> dict:
    """The rates of each robot (the last axis), pooled over every other axis; NaN where
    undefined."""
    axes = tuple(range(np.ndim(prediction) - 1))
    per_robot = confusion_counts(prediction, truth, counted, axis=axes)
    return rate_arrays(*(per_robot[name] for name in COUNT_NAMES))
