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
# Planners that run a model and take the device profile's thread count (`threads=`): rl's
# onnxruntime session (intra-op threads). The others are single-threaded numpy.
THREADED_PLANNERS: dict[str, Callable[..., Planner]] = {"rl": RLPlanner}


def make_planner(name: str, threads: int | None = None) -> Planner:
    """A planner by name. `threads` (a mission's device profile `threads`, `searchtta profile`'s
    thread count) reaches the planners that run a model (THREADED_PLANNERS); None: their default."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(PLANNERS)}")
    if threads is not None and name in THREADED_PLANNERS:
        return THREADED_PLANNERS[name](threads=threads)
    return PLANNERS[name]()


__all__ = ["PLANNERS", "THREADED_PLANNERS", "Planner", "make_planner"]
