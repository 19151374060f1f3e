"""Partners: whatever fills a seat of the maze."""

from partners.base import Partner, Random, Zero
from partners.registry import make_partner
from partners.waypoint import WaypointController, WaypointGains

__all__ = ["Partner", "Random", "WaypointController", "WaypointGains", "Zero", "make_partner"]
