"""The study configs shipped in ``coplay/analysis/studies/``, listed without loading the analysis."""

from __future__ import annotations

from importlib import resources


def shipped() -> list[str]:
    """The names of the shipped study configs (``paper``, ``paper-adaptive``, ``small``, ...), sorted."""
    folder = resources.files("coplay.analysis") / "studies"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))
