"""Partners: whatever fills a seat of the maze.

``ProxyPartner`` and ``LearnedPartner`` need torch, ``OptiTrackHuman`` the NatNet client: each is imported on
first use.
"""

from typing import Any

from partners.base import Partner, PartnerBase, Random, Zero
from partners.registry import make_partner
from partners.replay import ReplayPartner
from partners.scripted import PERSONAS, Persona, ScriptedHuman, load_personas
from partners.waypoint import WaypointController, WaypointGains

__all__ = [
    "PERSONAS",
    "LearnedPartner",
    "OptiTrackHuman",
    "Partner",
    "PartnerBase",
    "Persona",
    "ProxyPartner",
    "Random",
    "ReplayPartner",
    "ScriptedHuman",
    "WaypointController",
    "WaypointGains",
    "Zero",
    "load_personas",
    "make_partner",
]


def __getattr__(name: str) -> Any:
    if name == "ProxyPartner":
        from partners.proxy import ProxyPartner

        return ProxyPartner
    if name == "LearnedPartner":
        from partners.learned import LearnedPartner

        return LearnedPartner
    if name == "OptiTrackHuman":
        from partners.optitrack import OptiTrackHuman

        return OptiTrackHuman
    raise AttributeError(f"module 'partners' has no attribute {name!r}")
