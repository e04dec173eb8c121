"""Test-session defaults."""

import os

# TADPolicy compiles its training rollouts by default (minutes of compile per process, repaid over a long run, not
# over a test's few updates): the suite runs eager unless the caller sets SB3_TAD_COMPILE. tests/test_compile.py
# clears it where it checks the compiled path.
os.environ.setdefault("SB3_TAD_COMPILE", "0")
