"""Planner registry: name -> factory."""

from __future__ import annotations

from collections.abc import Callable

from onboard.planners.base import Planner
from onboard.planners.greedy import GreedyPlanner
from onboard.planners.info_surfing import InformationSurfingPlanner
from onboard.planners.lawnmower import LawnmowerPlanner
from onboard.planners.lookahead import LookaheadPlanner
from onboard.planners.rl import RLPlanner

PLANNERS: dict[str, Callable[[], Planner]] = {
    "lawnmower": LawnmowerPlanner,
    "is": InformationSurfingPlanner,
    "greedy": GreedyPlanner,
    "lookahead": LookaheadPlanner,
    "rl": RLPlanner,
}


def make_planner(name: str) -> Planner:
    try:
        return PLANNERS[name]()
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(PLANNERS)}") from None


__all__ = ["PLANNERS", "Planner", "make_planner"]
