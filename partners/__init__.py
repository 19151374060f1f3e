"""Partners: whatever fills a seat of the maze.

- ``Partner`` (the protocol), ``PartnerBase``, and the trivial ``Zero`` and ``Random``;
- ``ScriptedHuman``: a human model from a ``Persona`` (``PERSONAS``, ``load_personas``), steering with the paper's
  P-law; ``WaypointController`` (``WaypointGains``): the same strategy with no human traits, noise on the action;
- ``ReplayPartner``: a recorded seat played back; ``ProxyPartner``: a network cloned from a recorded seat;
- ``LearnedPartner``: a trained agent, from its agent file (``AgentFile``, ``read_agent_file``, ``CheckpointError``);
- ``OptiTrackHuman``: a person in the lab, through a handheld tray OptiTrack tracks;
- ``make_partner``: any of them from a spec such as ``scripted:expert`` or ``learned:agent.pt``.

``ProxyPartner`` and ``LearnedPartner`` need torch, ``OptiTrackHuman`` the NatNet client: each is imported on
first use.
"""

from coplay.core.lazy import lazy_exports
from partners.agent_file import AgentFile, CheckpointError, read_agent_file
from partners.base import Partner, PartnerBase, Random, Zero
from partners.registry import make_partner
from partners.replay import ReplayPartner
from partners.scripted import PERSONAS, Persona, ScriptedHuman, load_personas
from partners.waypoint import WaypointController, WaypointGains

__all__ = [
    "PERSONAS",
    "AgentFile",
    "CheckpointError",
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
    "read_agent_file",
]


# The partners that need torch or the NatNet client, imported on first use.
__getattr__, __dir__ = lazy_exports(__name__, {"proxy": ("ProxyPartner",), "learned": ("LearnedPartner",),
                                                "optitrack": ("OptiTrackHuman",)})  # fmt: skip
