"""What the drive and the ball fits share: ``mujoco.minimize.least_squares`` (with a soft norm), the clustered
sandwich covariance of its optimum, and ``Estimate``, a fitted value with its 95% interval."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Progress = Callable[[str], None]
# Frames whose error is more than this many robust standard deviations are left out of the final fits: a ball that
# went through the diagonal's opening where the model's struck its end, a frame of the lab that ran late.
OUTLIER = 5.0
CLUSTER_FRAMES = 10  # frames (2 s) whose errors the intervals let share: longer than the observer's memory


@dataclass(frozen=True)
class Estimate:
    """A fitted (or measured) value with its 95% interval, in SI units; ``prior`` is the recordings' config's."""

    name: str
    value: float
    low: float
    high: float
    unit: str
    prior: float | None = None
    at_bound: bool = False  # the fit ended on a bound of its box: the interval means little

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        half = (self.high - self.low) / 2
        prior = "" if self.prior is None else f" (recorded config {self.prior:.4g})"
        bound = " AT ITS BOUND" if self.at_bound else ""
        return f"{self.name} = {self.value:.4g} +- {half:.2g} {self.unit}{prior}{bound}"


def _covariance(residual: np.ndarray, jacobian: np.ndarray, clusters: np.ndarray, soft: float | None) -> np.ndarray:
    """The parameters' covariance at the optimum (in the solver's units), robust to what the textbook one is not.

    The textbook s^2 (J^T J)^-1 (``mujoco.sysid.calculate_intervals``'s) takes every residual as independent with
    one variance. Here successive frames share errors (the observer carries each into the next prediction, a real
    drive's slips last a while) and the residuals' spread differs between frames (along a wall, in the open), so
    this is the M-estimator's sandwich A^-1 B A^-1, with A = J^T diag(psi') J and B the outer products of
    J^T psi summed within each cluster of residuals (``clusters``: an id per residual, runs of frames), psi the
    norm's derivative (r, or r / sqrt(1 + (r / soft)^2) for the soft norm).
    """
    r, J = residual, jacobian
    if soft is None:
        psi, dpsi = r, np.ones_like(r)
    else:
        w = 1.0 / np.sqrt(1.0 + (r / soft) ** 2)
        psi, dpsi = r * w, w**3
    a = np.linalg.pinv(J.T @ (dpsi[:, None] * J))
    ids, where = np.unique(clusters, return_inverse=True)
    scores = np.zeros((len(ids), J.shape[1]))
    np.add.at(scores, where, J * psi[:, None])
    used = scores[np.any(scores != 0, axis=1)]
    c, p = len(used), J.shape[1]
    b = used.T @ used * (c / max(c - p, 1))  # the small-sample correction of clustered sandwiches
    return a @ b @ a


def _frame_clusters(frames: Sequence[int], per: int, block: int = CLUSTER_FRAMES) -> np.ndarray:
    """A cluster id for each residual: ``per`` residuals a frame, each trial's frames in runs of ``block``."""
    ids, start = [], 0
    for count in frames:
        ids.append(start + np.arange(count) // block)
        start += count // block + 1
    return np.repeat(np.concatenate(ids), per)


def _estimate(
    name: str, value: float, sd: float, unit: str, prior: float | None, bounds: tuple[float, float]
) -> Estimate:
    span = bounds[1] - bounds[0]
    at_bound = min(value - bounds[0], bounds[1] - value) < 1e-6 * span
    return Estimate(name, value, value - 1.96 * sd, value + 1.96 * sd, unit, prior, bool(at_bound))


def _least_squares(
    x0: np.ndarray,
    residual: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray, np.ndarray], np.ndarray],
    bounds: tuple[np.ndarray, np.ndarray],
    what: str,
    progress: Progress | None,
    max_iter: int,
    soft: float | None = None,
) -> tuple[np.ndarray, int]:
    """``mujoco.minimize.least_squares``; with ``soft``, of the pseudo-Huber norm that is quadratic within ``soft``
    of zero and linear beyond (``_soft_l1``)."""
    from mujoco import minimize

    def report(trace: Sequence[Any]) -> None:
        if progress is not None:
            progress(f"{what}: iteration {len(trace)}, cost {2 * float(trace[-1].objective):.6g}")

    norm = minimize.Quadratic() if soft is None else _soft_l1(soft)
    # A regulariser that grows tenfold on a failed step (not 1.26-fold): each try costs a whole replay.
    x, trace = minimize.least_squares(x0, residual, bounds=[bounds[0], bounds[1]], jacobian=jacobian, norm=norm,
                                      xtol=1e-4, gtol=1e-10, mu_factor=10.0, max_iter=max_iter, verbose=0,
                                      iter_callback=report)  # fmt: skip
    return np.asarray(x, dtype=np.float64).ravel(), len(trace)


def _soft_l1(delta: float) -> Any:
    """The pseudo-Huber norm sum(delta^2 (sqrt(1 + (r / delta)^2) - 1)), a ``mujoco.minimize.Norm``.

    Its Hessian is the Gauss-Newton one with each residual weighted by 1 / sqrt(1 + (r / delta)^2) (iteratively
    reweighted least squares): a frame whose error is many deltas off counts as if it were about delta off.
    """
    from mujoco import minimize

    class SoftL1(minimize.Norm):
        def value(self, r: np.ndarray) -> np.float64:
            return np.float64(np.sum(delta**2 * (np.sqrt(1.0 + (r / delta) ** 2) - 1.0)))

        def grad_hess(self, r: np.ndarray, proj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            w = 1.0 / np.sqrt(1.0 + (r / delta) ** 2)
            return proj.T @ (w * r), proj.T @ (w * proj)

    return SoftL1()
