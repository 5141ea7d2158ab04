"""Scenarios: the world a fail-safe plan is made in.

The ego vehicle and its start state, static and moving obstacles, and the drivable road
(:mod:`scenarios.model`); JSON and CommonRoad XML reading (:mod:`scenarios.io`, :mod:`scenarios.commonroad`);
the policy for vehicles behind the ego (:mod:`scenarios.followers`); a hand-made library
(:mod:`scenarios.library`) and a seeded generator (:mod:`scenarios.generator`).

Imports point one way: scenarios may use :mod:`primitives`, never ``planner`` or ``server``.
"""

from primitives import FailsafeError  # the project's one error root, re-exported

from .errors import ScenarioError
from .followers import FollowerPolicy, excluded_ids, follower_ids
from .generator import generate_scenarios
from .io import load_scenario, save_scenario, scenario_from_dict, scenario_to_dict
from .library import library_paths, load_library
from .model import Circle, Obstacle, ObstacleState, Polygon, Rectangle, Road, Scenario
from .prediction import OccupancyPrediction, predict_occupancy

__all__ = [
    "FailsafeError",
    "Circle",
    "FollowerPolicy",
    "Obstacle",
    "ObstacleState",
    "OccupancyPrediction",
    "Polygon",
    "Rectangle",
    "Road",
    "Scenario",
    "ScenarioError",
    "excluded_ids",
    "follower_ids",
    "generate_scenarios",
    "library_paths",
    "load_library",
    "load_scenario",
    "predict_occupancy",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
]
