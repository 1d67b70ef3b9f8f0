"""Scenario schema: TOML → frozen Structs, unknown keys rejected, errors name the field."""

from swarm._scenario import (
    ActuationSpec,
    ConvergenceSpec,
    GainsSpec,
    GraphSpec,
    InitSpec,
    RuntimeSpec,
    Scenario,
    ScenarioError,
    ScheduleSpec,
    builtin_scenarios,
    decode_scenario,
    initial_state,
    load_scenario,
)

__all__ = [
    "ActuationSpec",
    "ConvergenceSpec",
    "GainsSpec",
    "GraphSpec",
    "InitSpec",
    "RuntimeSpec",
    "Scenario",
    "ScenarioError",
    "ScheduleSpec",
    "builtin_scenarios",
    "decode_scenario",
    "initial_state",
    "load_scenario",
]
