"""Test configuration: Hypothesis runs a fixed, reproducible set of examples under CI (``CI`` set), so a
submission's CI result does not depend on luck; locally it explores new examples on every run."""

import os
import signal

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# The Ctrl-C tests send real SIGINTs, to this process and to the commands they start, as a terminal would.
# A shell starts a background job with SIGINT ignored, and Python installs no KeyboardInterrupt handler for
# an ignored signal (nor do the children, which inherit it). Give the test run the terminal's disposition,
# so the tests do not depend on how pytest was launched.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
