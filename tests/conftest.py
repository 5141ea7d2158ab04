"""Suite-wide settings: the hypothesis profile (reproducible, no deadlines, bounded example counts)."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

# derandomize: the same examples on every run and machine (CI is reproducible; a failure prints its example);
# deadline None: a busy machine cannot fail a test by being slow; database None: nothing is read from or
# written to .hypothesis between runs.  Tests pick their own max_examples to keep the suite fast.
settings.register_profile(
    "failsafe",
    derandomize=True,
    deadline=None,
    database=None,
    max_examples=50,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("failsafe")
