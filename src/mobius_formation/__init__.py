"""mobius-formation: phase-coordinated circular formations of unicycles inside a
non-concentric geofence (Singh & Jain), with a barrier-safe stiff simulator.

The small public surface::

    from mobius_formation import load_scenario, simulate, check_feasibility, Controller

    problem = load_scenario("paper-sync")        # a built-in name or a path to a TOML file
    result = simulate(problem)                   # SimulationResult: status, message, samples
    print(result.status, result.message)
"""

from mobius_formation._version import __version__ as __version__
from mobius_formation.analysis.feasibility import FeasibilityReport, check_feasibility
from mobius_formation.config.scenario import ScenarioError, builtin_scenarios, load_scenario
from mobius_formation.model.control import ControlLaw, Controller, Gains
from mobius_formation.model.geometry import Geometry, GeometryError
from mobius_formation.model.graphs import Graph
from mobius_formation.model.problem import InitialState, Problem
from mobius_formation.sim.simulate import InfeasibleProblemError, SimulationResult, simulate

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
