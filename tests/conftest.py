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


def pytest_collection_modifyitems(config, items):
    """Tests that share a module-scoped fixture of their module (a server, a worker pool, a batch run, the
    library's plans) run on one xdist worker (``--dist loadgroup``), so the fixture is built once, not once per
    worker; the other tests spread freely."""
    import pytest

    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        for name in info.names_closure:
            definitions = info.name2fixturedefs.get(name, ())
            if any(d.scope == "module" and d.func.__module__ == item.module.__name__ for d in definitions):
                item.add_marker(pytest.mark.xdist_group(item.module.__name__))
                break
