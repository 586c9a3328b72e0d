"""The figures the commands write with ``--plots``, as PNG files in a folder (rendering only:
the metrics, ROC curves and AUC come computed by :mod:`jaxknn.metrics` and the experiments)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxknn.report import figures


class _Folder:
    """Saves figures into one folder and remembers the paths written."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.written: list[Path] = []

    def save(self, figure, name: str) -> None:
        figures.save(figure, self.directory / name)
        self.written.append(self.directory / name)


def _bin_centres(calibration: dict) -> tuple[np.ndarray, list]:
    edges = np.array(calibration["bin_edges"])
    observed = [np.nan if v is None else v for v in calibration["observed_rate"]]
    return (edges[1:] + edges[:-1]) / 2, observed


def write_evaluation_plots(directory: Path, swarm, result, payload: dict) -> list[Path]:
    """The evaluate figures; ``result`` the cross-validation, ``payload`` its JSON."""
    from jaxknn.metrics import per_robot_rates, roc_auc, roc_by_threshold

    folder = _Folder(directory)
    metrics, observation, setting = payload["metrics"], payload["observation"], payload["setting"]
    label = f"k={setting['k']}, alpha={setting['alpha']:g}, beta={setting['beta']:g}"
    title = f"pooled confusion matrix, {label}, q={setting['q']:g}"
    folder.save(figures.confusion_figure(metrics["pooled"], title), "confusion.png")
    folder.save(figures.neighbour_count_figure(metrics["by_neighbour_count"],
                                               f"by neighbour count, {label}"),
                "by_neighbour_count.png")  # fmt: skip
    robot_ba = per_robot_rates(result.prediction, result.truth, result.counted)
    folder.save(figures.focal_plane_values_figure(
        swarm.centers, robot_ba["balanced_accuracy"], "balanced accuracy",
        f"per-robot balanced accuracy, {label}"), "focal_plane_balanced_accuracy.png")  # fmt: skip
    decisions = observation["min_rate_decision_accuracy"]
    folder.save(figures.observation_figure(
        observation["predicted_rate"], observation["true_rate"], [float(r) for r in decisions],
        list(decisions.values()), f"observation level, {label}"), "observation.png")  # fmt: skip
    centres, observed = _bin_centres(observation["calibration"])
    folder.save(figures.calibration_figure(centres, observed,
                                           observation["calibration"]["robots"],
                                           f"calibration of Gamma, {label}"),
                "calibration.png")  # fmt: skip
    qs = np.linspace(0.0, 1.0, 21)
    fpr, tpr = roc_by_threshold(result.gamma, result.truth, result.counted, qs)
    curves = {"varying q": (fpr, tpr, qs)}
    aucs = {"varying q": roc_auc(fpr, tpr)}
    folder.save(figures.roc_figure(curves, aucs, f"ROC by q, {label}"), "roc_q.png")
    return folder.written


def write_sweep_plots(directory: Path, result, grid) -> list[Path]:
    """Sweep figures (a :class:`jaxknn.experiments.sweep.SweepResult`): curves against k and
    alpha = beta at the best balanced-accuracy setting, ROC curves with AUC."""
    from jaxknn.experiments.sweep import along, best_index, diagonal

    summary = result.summary
    folder = _Folder(directory)
    index = best_index(summary, grid)
    if index is None:
        return []
    best = summary.best["balanced_accuracy"]
    where = ", ".join(f"{n}={best[n]:g}" for n in ("alpha", "beta", "q"))
    if len(summary.axes["k"]) > 1:
        for name, metrics in (
            ("rates_vs_k.png", {"TPR": "tpr", "TNR": "tnr", "balanced accuracy":
                                "balanced_accuracy"}),
            ("precision_recall_f1_vs_k.png", {"precision": "precision", "recall (TPR)": "tpr",
                                              "F1": "f1"}),
        ):  # fmt: skip
            curves = {label: along(summary, grid, "k", m, index).metric
                      for label, m in metrics.items()}  # fmt: skip
            folder.save(figures.sweep_curve_figure(summary.axes["k"], curves, "k (neighbours)",
                                                   f"against k at {where}"), name)  # fmt: skip
    labels = {"TPR": "tpr", "TNR": "tnr", "balanced accuracy": "balanced_accuracy"}
    traced = {label: diagonal(summary, grid, m, index) for label, m in labels.items()}
    if all(curve is not None for curve in traced.values()):
        at_k = f"k={best['k']}, q={best['q']:g}"
        folder.save(figures.sweep_curve_figure(
            traced["TPR"].values, {n: c.metric for n, c in traced.items()}, "alpha = beta",
            f"against alpha = beta at {at_k}"), "rates_vs_alpha_beta.png")  # fmt: skip
    if result.roc:
        folder.save(figures.roc_figure(result.roc, result.auc, f"ROC at k={best['k']}"),
                    "roc.png")  # fmt: skip
    return folder.written


def calibration_plot(directory: Path, payload: dict) -> Path:
    """``calibration_learned_vs_knn.png``: both predictors' calibration curves and ECE."""
    curves = {}
    knn = f"k-NN, k={payload['setting']['k']}"
    for label, observation in (("learned", payload["learned"]["observation"]),
                               (knn, payload["observation"])):  # fmt: skip
        centres, observed = _bin_centres(observation["calibration"])
        curves[label] = (centres, observed, observation["expected_calibration_error"])
    path = Path(directory) / "calibration_learned_vs_knn.png"
    figure = figures.calibration_comparison_figure(curves, "calibration on the same splits")
    figures.save(figure, path)
    return path


def plot_prediction(output: Path, plan, plan_path: Path, gamma, label: str) -> None:
    """``predict --plot``: Gamma of the one configuration, or its mean over the plan."""
    single = plan.n_configs == 1
    figures.save(
        figures.focal_plane_values_figure(
            plan.centers,
            gamma[0] if single else gamma.mean(axis=0),
            "predicted probability Gamma" if single else "mean Gamma over the plan",
            f"{plan_path.name}: predicted probability of convergence{label}",
        ),
        output,
    )
