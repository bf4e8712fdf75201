"""A 2D laser world simulator with ground truth (issue 5).

:mod:`objectmap.sim.truth` defines the ground-truth files every simulation
folder holds, and reads and writes them. :mod:`~objectmap.sim.scenario` reads
scenario YAML files (built-in ones in ``objectmap/sim/scenarios/``),
:mod:`~objectmap.sim.world` turns one into geometry and planned motion,
:mod:`~objectmap.sim.laser` casts the beams, and
:mod:`~objectmap.sim.simulate` streams frames (:class:`Simulator`) or writes
a simulation folder (:func:`simulate`).
"""

from objectmap.lazy import exports_of, lazy_exports

__getattr__ = lazy_exports(__name__, {
    **exports_of("objectmap.sim.scenario",
        "OBJECT_CLASSES", "Scenario", "ScenarioError", "builtin_scenarios", "load_scenario", "scenario_from_dict"),
    **exports_of("objectmap.sim.simulate", "Frame", "SimulationSummary", "Simulator", "simulate"),
    **exports_of("objectmap.sim.truth",
        "NO_RETURN", "STATIC_WORLD", "Entity", "Truth", "TruthError", "read_truth", "write_truth"),
})

__all__ = [
    "NO_RETURN",
    "OBJECT_CLASSES",
    "STATIC_WORLD",
    "Entity",
    "Frame",
    "Scenario",
    "ScenarioError",
    "SimulationSummary",
    "Simulator",
    "Truth",
    "TruthError",
    "builtin_scenarios",
    "load_scenario",
    "read_truth",
    "scenario_from_dict",
    "simulate",
    "write_truth",
]
