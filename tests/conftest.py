"""Suite-wide settings.

Hypothesis runs derandomized and without a per-example deadline: the suite gives the same
verdict on every run (CI lands or rejects on it), and a loaded 2-core machine does not turn a
slow example into a failure. Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random
examples (a counterexample found that way becomes an ``@example`` in the test).
"""
from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("suite", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "suite"))
