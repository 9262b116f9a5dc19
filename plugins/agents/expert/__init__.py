"""The privileged expert (the role of the paper's Roach): it drives from the world state and
labels what ``tocd-bench collect`` records.

- :mod:`.planner`: the registered ``expert`` agent (speed profile, Stanley steering, PID);
- :mod:`.labels`: its per-slot plan (waypoints, speeds, target speed) and scene facts.
"""

from .labels import AFFORDANCES, ExpertPlan
from .planner import ExpertAgent, ExpertConfig

__all__ = ["AFFORDANCES", "ExpertAgent", "ExpertConfig", "ExpertPlan"]
