"""The scenario: one TOML file describing a whole run, validated once, before anything starts.

``load_scenario(name_or_path, overrides)`` reads a shipped scenario (``shipped/*.toml``) or
a file, applies dotted overrides and returns a frozen :class:`Scenario`. The expressions a
scenario writes (references, constraints) are checked and compiled by :mod:`.expressions`.
"""
from cosim.scenario.loader import (
    DEFAULT_SCENARIO,
    AuthConfig,
    LogConfig,
    ModelRef,
    Scenario,
    TLSConfig,
    TransportConfig,
    load_scenario,
    parse_scenario,
    scenario_from_mapping,
    shipped_scenarios,
)

__all__ = [
    "DEFAULT_SCENARIO", "AuthConfig", "LogConfig", "ModelRef", "Scenario", "TLSConfig", "TransportConfig",
    "load_scenario", "parse_scenario", "scenario_from_mapping", "shipped_scenarios",
]
