"""ProxyPartner: a human proxy cloned from recordings of one seat (behaviour cloning).

A small MLP maps the seat's recent observations (people react late, so the
last few frames, not only the current one) to what the seat did. Where the
recordings hold the seat's intent (the handheld tray's angle) the proxy learns
that and acts through the same P-law the person did, so the known part of the
interface stays exact; otherwise it learns the actions themselves. Inputs and
target are standardised by the training data, and the statistics are saved
with the proxy. People are noisy: by default the proxy adds noise with the
spread of what it could not predict (its training residual).
"""

from __future__ import annotations

import hashlib
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from coplay.core.errors import ConfigError, FileError
from coplay.core.files import error_detail, write_atomic
from coplay.env import check_seat
from coplay.physics.tray import STATE_NAMES
from coplay.play.partner import PartnerDescription, StepInfo
from coplay.play.recording import Recording, load
from partners.agent_file import read_torch_file
from partners.base import PartnerBase
from partners.waypoint import AXIS, p_law

FORMAT = "coplay-proxy"
FORMAT_VERSION = 1
TARGETS = ("intent", "action")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ProxyFileError(FileError):
    """A proxy file that cannot be loaded: missing, corrupt, foreign or of another version."""


def _network(inputs: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1)
    )


def _windows(states: np.ndarray, history: int) -> np.ndarray:
    """Row k: the states of frames k, k-1, ..., k-history+1 (the first frame repeated before the start)."""
    padded = np.concatenate([np.repeat(states[:1], history - 1, axis=0), states])
    return np.concatenate([padded[history - 1 - j : len(padded) - j] for j in range(history)], axis=1)


def _loaded(recordings: Sequence[str | Path | Recording]) -> list[Recording]:
    loaded = [r if isinstance(r, Recording) else load(r) for r in recordings]
    if not loaded:
        raise ConfigError("no recordings given")
    return loaded


def _columns(recordings: Sequence[Recording], seat: str, history: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Windows of raw states, and the seat's recorded action, intent and angle, frame by frame."""
    windows: list[np.ndarray] = []
    series: dict[str, list[np.ndarray]] = {"action": [], "intent": [], "angle": []}
    angle_name = STATE_NAMES[AXIS[seat].angle]
    for recording in recordings:
        for trial in recording.trials:
            table = trial.table
            if table.num_rows == 0:
                continue
            states = np.stack([table.column(n).to_numpy() for n in STATE_NAMES], axis=1).astype(np.float32)
            windows.append(_windows(states, history))
            series["action"].append(np.clip(table.column(f"action_{seat}").to_numpy(), -1.0, 1.0))
            series["intent"].append(table.column(f"intent_{seat}").to_numpy())
            series["angle"].append(table.column(angle_name).to_numpy())
    if not windows:
        raise ConfigError(f"the recordings {[str(r.path) for r in recordings]} hold no frames to learn from")
    return np.concatenate(windows), {k: np.concatenate(v).astype(np.float64) for k, v in series.items()}


class ProxyPartner(PartnerBase):
    """A cloned seat. Build one with ``ProxyPartner.fit`` or ``ProxyPartner.load``.

    Args:
        network: the MLP from a window of ``history`` standardised states (8 each, newest first) to the
            standardised target; it is put in eval mode.
        settings: what ``fit`` records and ``save`` writes with the weights: the ``seat`` it was cloned from,
            ``history`` (frames), ``target`` (``"intent"`` or ``"action"``), the P-law's ``gain``, the
            standardisation statistics (``state_mean``, ``state_spread``, ``target_mean``, ``target_spread``),
            and optionally its ``name`` and ``residual_spread``, the spread of its training residual.
        stochastic: add noise with the spread of the training residual to each predicted target, as people are
            noisy; False acts with the prediction alone.

    Raises:
        ConfigError: settings whose ``seat`` is not one of the two seats.
    """

    def __init__(self, network: nn.Module, settings: dict[str, Any], *, stochastic: bool = True) -> None:
        self.network = network.eval()
        self.settings = settings
        self.trained_seat = check_seat(settings["seat"])
        self.history = int(settings["history"])
        self.target = settings["target"]
        self.gain = float(settings["gain"])
        self.stochastic = stochastic
        self._in_mean = np.tile(np.asarray(settings["state_mean"], np.float32), self.history)
        self._in_spread = np.tile(np.asarray(settings["state_spread"], np.float32), self.history)
        self.name = settings.get("name", f"proxy({self.trained_seat})")
        self.seat = self.trained_seat
        self._seen: deque[np.ndarray] = deque(maxlen=self.history)
        self._rng = np.random.default_rng()
        self._intent: float | None = None
        self.file: str | None = None  # where it was saved or loaded, and that file's hash
        self.sha256: str | None = None

    @classmethod
    def fit(
        cls,
        recordings: Sequence[str | Path | Recording],
        seat: str,
        *,
        history: int = 3,
        hidden: int = 64,
        epochs: int = 60,
        batch_size: int = 256,
        learning_rate: float = 2e-3,
        target: str | None = None,
        seed: int = 0,
        name: str | None = None,
    ) -> ProxyPartner:
        """Clone ``seat``: least-squares regression of its intent (or action) on its recent observations.

        An MLP (two tanh layers of ``hidden`` units) is fitted by Adam to the mean squared error of the
        standardised target, over every frame of every trial in ``recordings``.

        Args:
            recordings: the recordings to learn from: session folders (or any file in one), or ``Recording``s
                already loaded.
            seat: the recorded seat to clone, ``"tilt_x"`` or ``"tilt_y"``; the proxy can fill only that seat.
            history: >= 1: frames of observation the network sees, the current one and the ``history - 1`` before
                it (the first frame repeated before a trial's start).
            hidden: units in each of the network's two hidden layers.
            epochs: passes over all the frames.
            batch_size: frames in each Adam step.
            learning_rate: Adam's learning rate.
            target: ``"intent"`` (rad, the handheld tray's angle, acted through the P-law) or ``"action"``;
                default: the intent where every recorded frame has one, else the action.
            seed: seeds torch's global RNG (the initial weights) and the order of the batches.
            name: the proxy's name (default ``proxy(NAME)``, NAME the first recording's partner name for the
                seat, else the seat).

        Returns:
            The fitted proxy, stochastic, with the spread of its training residual in
                ``settings["residual_spread"]``; it is not saved (``save``).

        Raises:
            ConfigError: an unknown seat, ``history`` < 1, no recordings or no frames in them, an unknown
                ``target``, or ``"intent"`` asked of recordings that lack the seat's intent on some frame.
            FileError: a recording that cannot be read (``RecordingError``: missing, corrupt, inconsistent).
        """
        check_seat(seat)
        if history < 1:
            raise ConfigError(f"history must be at least 1 frame, got {history}")
        loaded = _loaded(recordings)
        windows, series = _columns(loaded, seat, history)
        has_intent = not np.isnan(series["intent"]).any()
        target = target or ("intent" if has_intent else "action")
        if target not in TARGETS:
            raise ConfigError(f"target must be one of {TARGETS}, got {target!r}")
        if target == "intent" and not has_intent:
            raise ConfigError(f"the recordings do not hold {seat}'s intent on every frame; clone its actions")

        states = windows[:, : len(STATE_NAMES)]
        recorded = loaded[0].seats.get(seat, {})
        settings: dict[str, Any] = {
            "seat": seat,
            "history": history,
            "hidden": hidden,
            "target": target,
            "gain": float((recorded.get("params") or {}).get("gain") or loaded[0].config.human_gain),
            "state_mean": states.mean(axis=0).tolist(),
            "state_spread": np.maximum(states.std(axis=0), 1e-6).tolist(),
            "target_mean": float(series[target].mean()),
            "target_spread": float(max(series[target].std(), 1e-6)),
            "name": name or f"proxy({recorded.get('name', seat)})",
            "trained_on": [str(r.path) for r in loaded],
            "trials": sum(len(r.trials) for r in loaded),
            "frames": len(windows),
            "epochs": epochs,
        }
        torch.manual_seed(seed)
        network = _network(windows.shape[1], hidden)
        proxy = cls(network, settings)
        xs = torch.from_numpy(proxy._standardise(windows))
        ys = torch.from_numpy(
            ((series[target] - settings["target_mean"]) / settings["target_spread"]).astype(np.float32)
        )[:, None]
        generator = torch.Generator().manual_seed(seed)
        optimiser = torch.optim.Adam(network.parameters(), lr=learning_rate)
        network.train()
        for _ in range(epochs):
            order = torch.randperm(len(xs), generator=generator)
            for start in range(0, len(xs), batch_size):
                idx = order[start : start + batch_size]
                loss = nn.functional.mse_loss(network(xs[idx]), ys[idx])
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
        network.eval()
        residual = series[target] - proxy._predict(windows)
        settings["residual_spread"] = float(residual.std())
        return proxy

    def _standardise(self, windows: np.ndarray) -> np.ndarray:
        return ((windows - self._in_mean) / self._in_spread).astype(np.float32)

    def _predict(self, windows: np.ndarray) -> np.ndarray:
        """The predicted target (intent in rad, or action) for each window of raw states."""
        with torch.no_grad():
            out = self.network(torch.from_numpy(self._standardise(windows)))[:, 0].numpy().astype(np.float64)
        return out * self.settings["target_spread"] + self.settings["target_mean"]

    def predicted_actions(self, recordings: Sequence[str | Path | Recording]) -> tuple[np.ndarray, np.ndarray]:
        """The proxy's noise-free actions on the recorded states, and the recorded actions.

        Args:
            recordings: the recordings of the seat it was cloned from (session folders or ``Recording``s).

        Returns:
            ``(predicted, recorded)``: two float64 arrays with one value per recorded frame, trial after trial.
                An intent proxy's predictions go through the P-law against the recorded tray angle and are clipped
                to [-1, 1]; the recorded actions are clipped to [-1, 1].

        Raises:
            ConfigError: no recordings, or no frames in them.
            FileError: a recording that cannot be read (``RecordingError``).
        """
        windows, series = _columns(_loaded(recordings), self.trained_seat, self.history)
        predicted = self._predict(windows)
        if self.target == "intent":
            predicted = np.clip(self.gain * (predicted - series["angle"]), -1.0, 1.0)
        return predicted, series["action"]

    def action_error(self, recordings: Sequence[str | Path | Recording]) -> float:
        """Mean squared error of the proxy's noise-free actions against the recorded ones, on the recorded states.

        Args:
            recordings: the recordings of the seat it was cloned from (session folders or ``Recording``s).

        Returns:
            The mean over every recorded frame of (predicted - recorded action) squared, in action units squared.

        Raises:
            ConfigError: no recordings, or no frames in them.
            FileError: a recording that cannot be read (``RecordingError``).
        """
        predicted, recorded = self.predicted_actions(recordings)
        return float(np.mean((predicted - recorded) ** 2))

    # -- the Partner protocol -------------------------------------------------------

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Start a trial in ``seat``; ``seed`` (when given) reseeds its noise.

        Raises:
            ValueError: a seat it was not cloned from (``ConfigError`` for one that is not a seat at all).
        """
        if check_seat(seat) != self.trained_seat:
            raise ValueError(f"this proxy was cloned from {self.trained_seat}; it cannot play {seat}")
        self.seat = seat
        self._seen.clear()
        self._intent = None
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        state = np.asarray(observation, dtype=np.float32)
        if not self._seen:
            self._seen.extend([state] * self.history)
        else:
            self._seen.append(state)
        value = float(self._predict(np.concatenate(list(reversed(self._seen)))[None])[0])
        if self.stochastic:
            value += self.settings.get("residual_spread", 0.0) * self._rng.standard_normal()
        if self.target == "intent":
            self._intent = value
            value = p_law(value, float(observation[AXIS[self.seat].angle]), self.gain)
        return np.array([min(max(value, -1.0), 1.0)], dtype=np.float32)

    def step_info(self) -> StepInfo:
        return {"intent": self._intent}

    def describe(self) -> PartnerDescription:
        keep = ("seat", "history", "target", "gain", "trained_on", "trials", "frames", "epochs", "residual_spread")
        return {
            "kind": "proxy",
            "name": self.name,
            "params": {k: self.settings.get(k) for k in keep} | {"stochastic": self.stochastic},
            "file": self.file,
            "sha256": self.sha256,
        }

    # -- files ------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the proxy (weights and settings) to ``path``, atomically.

        Args:
            path: the file to write (``.pt`` by convention); missing parent folders are made.

        Returns:
            ``path``, as a ``Path``; the proxy's ``file`` and ``sha256`` now name it and its bytes.
        """
        from coplay.core.version import __version__

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "coplay_version": __version__,
            "settings": self.settings,
            "state_dict": self.network.state_dict(),
        }
        write_atomic(path, lambda file: torch.save(payload, file))
        self.file, self.sha256 = str(path), _sha256(path)
        return path

    @classmethod
    def load(cls, path: str | Path, *, stochastic: bool = True) -> ProxyPartner:
        """The proxy saved at ``path`` (by ``save`` or ``coplay fit-proxy``).

        It is loaded with ``torch.load(weights_only=True)``: tensors and plain containers, never code.

        Args:
            path: the proxy file.
            stochastic: add noise with the spread of the training residual to each prediction; False acts with
                the prediction alone.

        Returns:
            The proxy, its ``file`` and ``sha256`` naming the file and its bytes.

        Raises:
            ProxyFileError: a file that cannot be used (a ``FileError``): missing, a folder, unreadable, empty,
                not a torch file, corrupt, holding Python objects, not a proxy file, of another format version, or
                with settings or weights that are incomplete or do not fit each other.
        """
        path = Path(path)
        payload = read_torch_file(path, "proxy file", error=ProxyFileError, problem="corrupt or not a proxy file")
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise ProxyFileError(f"{path}: not a coplay proxy file")
        if payload.get("format_version") != FORMAT_VERSION:
            raise ProxyFileError(
                f"{path}: proxy format version {payload.get('format_version')!r}; "
                f"this coplay reads version {FORMAT_VERSION}"
            )
        try:
            settings = payload["settings"]
            network = _network(len(STATE_NAMES) * int(settings["history"]), int(settings["hidden"]))
            network.load_state_dict(payload["state_dict"])
            proxy = cls(network, settings, stochastic=stochastic)
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise ProxyFileError(
                f"{path}: incomplete or inconsistent proxy file ({type(error).__name__}: {error_detail(error)})"
            ) from None
        proxy.file, proxy.sha256 = str(path), _sha256(path)
        return proxy
