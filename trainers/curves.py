"""The learning curve of a training run: mean test score with its standard error, and test success."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.plotting import pyplot, save


def curve_points(history: Sequence[dict[str, Any]]) -> list[dict[str, float]]:
    """One point per test step of the learner: frames trained, mean score, its SEM, success rate, n."""
    points = []
    steps = sorted({r["step"] for r in history if r["kind"] == "test" and r["agent"] == "learner"})
    for step in steps:
        rows = [r for r in history if r["kind"] == "test" and r["agent"] == "learner" and r["step"] == step]
        scores = np.array([r["score"] for r in rows], dtype=float)
        sem = scores.std(ddof=1) / np.sqrt(len(scores)) if len(scores) > 1 else float("nan")
        points.append(
            {
                "step": step,
                "frames": rows[-1]["agent_frames"],
                "mean_score": float(scores.mean()),
                "score_sem": float(sem),
                "success_rate": float(np.mean([r["success"] for r in rows])),
                "n": len(rows),
            }
        )
    return points


def block_success(history: Sequence[dict[str, Any]], block: int = 10) -> list[float]:
    """Success rate of the training trials in consecutive blocks of ``block`` (a last partial block too)."""
    wins = [bool(r["success"]) for r in history if r["kind"] == "train"]
    return [float(np.mean(wins[i : i + block])) for i in range(0, len(wins), block)]


def plot_learning_curve(history: Sequence[dict[str, Any]], path: str | Path, *, title: str = "") -> Path | None:
    """Draw the test curve and, beside it, training success per 10-trial block, to ``path`` (PNG).

    A run without tests (co-learning) gets the blocks alone. None, and nothing
    written, when the run had neither tests nor training trials.
    """
    from coplay.core.plotting import FIGURE_LOCK

    with FIGURE_LOCK:
        return _plot_learning_curve(history, path, title=title)


def _plot_learning_curve(history: Sequence[dict[str, Any]], path: str | Path, *, title: str) -> Path | None:
    points, blocks = curve_points(history), block_success(history)
    if not points and not blocks:
        return None
    plt = pyplot()
    if points:
        fig, (score_axis, block_axis) = plt.subplots(1, 2, figsize=(11, 4.0), dpi=110, width_ratios=[3, 2])
        _plot_tests(score_axis, points)
    else:
        fig, block_axis = plt.subplots(figsize=(6, 4.0), dpi=110)
    block_axis.bar(np.arange(1, len(blocks) + 1), blocks, color="tab:orange")
    block_axis.set_xlabel("block of 10 training trials")
    block_axis.set_ylabel("training success rate")
    block_axis.set_ylim(0, 1.05)
    block_axis.set_title("training trials (sampled actions)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def _plot_tests(score_axis: Any, points: list[dict[str, float]]) -> None:
    frames = [p["frames"] for p in points]
    score_axis.errorbar(
        frames,
        [p["mean_score"] for p in points],
        yerr=_sem_bars(points),
        marker="o",
        capsize=3,
        color="tab:blue",
        label="mean test score (± SEM)",
    )
    score_axis.set_xlabel("frames of training play")
    score_axis.set_ylabel("score (200 - frames to goal; 0 without it)")
    score_axis.set_ylim(0, 200)
    success_axis = score_axis.twinx()
    success_axis.plot(frames, [p["success_rate"] for p in points], "s--", color="tab:green", label="test success")
    success_axis.set_ylim(0, 1.05)
    success_axis.set_ylabel("success rate")
    handles = score_axis.get_legend_handles_labels()[0] + success_axis.get_legend_handles_labels()[0]
    score_axis.legend(handles, [h.get_label() for h in handles], loc="lower right", fontsize=8)
    score_axis.set_title("tests (mean action)", fontsize=9)
    score_axis.grid(alpha=0.3)


def plot_runs(runs: dict[str, Sequence[dict[str, Any]]], path: str | Path, *, title: str = "") -> Path | None:
    """The test curves of several runs (label -> trial history) on one set of axes, to ``path`` (PNG)."""
    curves = {label: curve_points(history) for label, history in runs.items()}
    curves = {label: points for label, points in curves.items() if points}
    if not curves:
        return None
    plt = pyplot()
    fig, axis = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for label, points in curves.items():
        axis.errorbar(
            [p["frames"] for p in points],
            [p["mean_score"] for p in points],
            yerr=_sem_bars(points),
            marker="o",
            markersize=3,
            capsize=2,
            label=label,
        )
    axis.set_xlabel("frames of training play")
    axis.set_ylabel("mean test score (± SEM)")
    axis.set_ylim(0, 200)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7, loc="lower right")
    axis.set_title(title, fontsize=9)
    return save(fig, path)


def _sem_bars(points: list[dict[str, float]]) -> list[float]:
    return [0.0 if np.isnan(p["score_sem"]) else p["score_sem"] for p in points]


def plot_diagnostics(rows: Sequence[dict[str, Any]], path: str | Path, *, title: str = "") -> Path | None:
    """What the learner did (``trainers.diagnostics.probe`` rows) against its updates, to ``path`` (PNG).

    Four panels: value estimates within the possible returns (shaded), TD error and gradient norms, alpha and
    the policy's entropy, the actor's saturation and the buffer's goal share. None without rows.
    """
    from coplay.core.plotting import FIGURE_LOCK

    if not rows:
        return None
    with FIGURE_LOCK:
        return _plot_diagnostics(rows, path, title=title)


def _plot_diagnostics(rows: Sequence[dict[str, Any]], path: str | Path, *, title: str) -> Path | None:
    plt = pyplot()
    seats = sorted({r["seat"] for r in rows})
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), dpi=100)
    values, errors, entropy, saturation = axes
    alpha_axis = entropy.twinx()
    for seat in seats:
        mine = [r for r in rows if r["seat"] == seat]
        x = [r["updates"] for r in mine]
        tag = f" ({seat})" if len(seats) > 1 else ""

        def column(name: str, mine: list[dict[str, Any]] = mine) -> list[float]:
            return [float(r[name]) for r in mine]

        values.plot(x, column("q_mean"), label=f"Q on stored actions{tag}")
        values.fill_between(x, column("q_min"), column("q_max"), alpha=0.15)
        values.plot(x, column("v_mean"), "--", label=f"V{tag}")
        errors.semilogy(x, column("td_error"), label=f"TD error (RMS){tag}")
        errors.semilogy(x, column("grad_norm_q"), ":", label=f"|grad Q|{tag}")
        errors.semilogy(x, column("grad_norm_actor"), "-.", label=f"|grad actor|{tag}")
        entropy.plot(x, column("entropy"), label=f"entropy (nats){tag}")
        entropy.plot(x, column("log_std"), "--", label=f"mean log-std{tag}")
        alpha_axis.semilogy(x, column("alpha"), ":", color="black", label=f"alpha{tag}")
        saturation.plot(x, column("saturation"), label=f"|mean action| > 0.99{tag}")
        saturation.plot(x, column("buffer_goal_share"), "--", label=f"buffer frames at the goal{tag}")
    first = [r for r in rows if r["seat"] == seats[0]]
    x = [r["updates"] for r in first]
    low, high = [float(r["return_low"]) for r in first], [float(r["return_high"]) for r in first]
    values.fill_between(x, low, high, color="tab:green", alpha=0.07, label="possible soft values")
    # The estimates set the scale: a fresh learner's soft bounds (alpha 1) reach 70.
    shown = [float(r[k]) for r in rows for k in ("q_min", "q_max", "v_mean")]
    pad = max(0.5 * (max(shown) - min(shown)), 0.5)
    values.set_ylim(min(shown) - pad, max(shown) + pad)
    values.set_title("value estimates (probed buffer rows)", fontsize=9)
    errors.set_title("TD error and gradient norms", fontsize=9)
    entropy.set_title("policy entropy; alpha (right, dotted)", fontsize=9)
    saturation.set_title("saturation and buffer", fontsize=9)
    saturation.set_ylim(-0.02, 1.02)
    for axis in axes:
        axis.set_xlabel("gradient updates")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save(fig, path)
