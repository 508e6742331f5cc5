"""The shipped scenarios, each with one line of what it shows (listed by ``cosim scenarios``)."""
from __future__ import annotations

import tomllib

from cosim.scenario.load import load_source, shipped_scenarios


def descriptions() -> dict[str, str]:
    """Each shipped scenario's name and its ``description`` line."""
    return {name: tomllib.loads(load_source(name).read_text(encoding="utf-8")).get("description", "")
            for name in shipped_scenarios()}
