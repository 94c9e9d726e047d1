"""mobius-formation: phase-coordinated circular formations of unicycles inside a
non-concentric geofence (Singh & Jain), with a barrier-safe stiff simulator.

The small public surface::

    from mobius_formation import load_scenario, simulate, check_feasibility, Controller

    problem = load_scenario("paper-sync")        # a built-in name or a path to a TOML file
    result = simulate(problem)                   # SimulationResult: status, message, samples
    print(result.status, result.message)
"""

from .control import ControlLaw, Controller, Gains
from .feasibility import FeasibilityReport, check_feasibility
from .geometry import Geometry, GeometryError
from .graphs import Graph
from .problem import InitialState, Problem
from .scenario import ScenarioError, builtin_scenarios, load_scenario
from .simulate import InfeasibleProblemError, SimulationResult, simulate

__version__ = "0.1.0"

__all__ = [
    "Controller",
    "ControlLaw",
    "Gains",
    "FeasibilityReport",
    "check_feasibility",
    "Geometry",
    "GeometryError",
    "Graph",
    "InitialState",
    "Problem",
    "ScenarioError",
    "builtin_scenarios",
    "load_scenario",
    "InfeasibleProblemError",
    "SimulationResult",
    "simulate",
]
