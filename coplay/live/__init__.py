"""The live-session shell that the lab and the web app share: people in seats, in real time."""

from coplay.live.session import PLAN_FILE, LivePlan, LiveSession

__all__ = ["PLAN_FILE", "LivePlan", "LiveSession"]
