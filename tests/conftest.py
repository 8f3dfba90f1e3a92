"""Test configuration: Hypothesis runs a fixed, reproducible set of examples under CI (``CI`` set), so a
submission's CI result does not depend on luck; locally it explores new examples on every run."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
