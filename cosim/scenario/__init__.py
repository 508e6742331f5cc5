"""The scenario: one TOML file describing a whole run, validated once, before anything starts.

A scenario names the plant, the controller's model, weights, horizon, bounds, penalties and
references, the run (initial state, duration, mode), the zenoh transport and the log::

    description = "..."          # optional, free text
    [plant]                      # the simulated process (plants.spec); default: the controller's model
    [controller]                 # model, params, Ts, horizon_steps | horizon, Q, R, P, x_ref, u_ref,
                                 # u_min, u_max
    [[controller.penalty]]       # soft state constraints C(x) <= 0, any number
    [controller.solver]          # controller.options.SolverOptions, by name
    [run]                        # x0, duration [s], mode = "lockstep" | "realtime"
    [transport]                  # listen / connect endpoints, timeout_s, [transport.tls], [transport.auth]
    [log]                        # dir, path, chunk_size [bytes] | chunk_duration [s]

``load_scenario(name_or_path, overrides)`` reads a shipped scenario (``shipped/*.toml``, by
name, e.g. ``"paper_literal"``) or a file, applies dotted overrides and returns a frozen
:class:`Scenario`. Relative paths (model files, FMUs, certificates) resolve against the
scenario file's folder; the log folder against the working directory of the run.

Where things are:

- :mod:`.load` - the entry points and the one pipeline (TOML, overrides, schema, build);
- :mod:`.schema` - the document's structure (tables, keys, types, ranges, defaults), with
  the kinds of values in :mod:`.values`; every structural problem is reported at once;
- :mod:`.problems` - how problems are worded and located (``[controller] Ts``);
- :mod:`.build` - the checks that need the controller's model, and the :class:`Scenario`;
- :mod:`.scenario` - the frozen result, :meth:`Scenario.resolved`, :meth:`Scenario.with_overrides`;
- :mod:`.resolved` - a scenario as resolved in a file, for a node in another process;
- :mod:`.overrides` - dotted keys, ``--set KEY=VALUE``; :mod:`.paths` - which values are files;
  :mod:`.catalogue` - the shipped scenarios' descriptions;
- :mod:`.expressions` - the safe expressions of references and constraints.
"""
from cosim.scenario.load import (
    DEFAULT_SCENARIO,
    load_scenario,
    load_source,
    parse_scenario,
    scenario_from_mapping,
    shipped_scenarios,
)
from cosim.scenario.overrides import format_override, parse_override
from cosim.scenario.resolved import write_resolved
from cosim.scenario.scenario import AuthConfig, LogConfig, ModelRef, Scenario, TLSConfig, TransportConfig

__all__ = [
    "DEFAULT_SCENARIO", "AuthConfig", "LogConfig", "ModelRef", "Scenario", "TLSConfig", "TransportConfig",
    "format_override", "load_scenario", "load_source", "parse_override", "parse_scenario", "scenario_from_mapping",
    "shipped_scenarios", "write_resolved",
]
