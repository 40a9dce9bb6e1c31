"""Test-wide settings.

Hypothesis runs derandomized (the same examples every run) with no per-example deadline, so
that CI on a loaded 2-core machine gives the same verdict twice. Set
``P3DX_HYPOTHESIS_EXPLORE=1`` to draw fresh examples (and keep any failure it finds as an
``@example``).
"""

import os

from hypothesis import settings

settings.register_profile("p3dx", deadline=None,
                          derandomize=os.environ.get("P3DX_HYPOTHESIS_EXPLORE") != "1")
settings.load_profile("p3dx")
