"""Shared test fixtures: paths to the real data in ../shared/data.

The reference data (real models written by other projects, with the values
their own libraries computed) lie in a folder beside the checkout, as CI lays
them.  A clone without that folder runs every other test; the ones that need
the data are skipped, all with the one reason :data:`SHARED_REASON`, and the
summary counts them.
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
HAVE_SHARED = SHARED.is_dir()

SHARED_REASON = (
    f"needs the reference data folder {SHARED}, beside the checkout (CI lays it there): "
    "model files copied from the upstream repositories gismo/gismo, gismo/gsElasticity, "
    "gismo/gsIncompressibleFlow, tataratat/splinepy, OpenCMISS/examples, cmlibs/zinc "
    "and the Sunnybrook cardiac atlas (cardiacatlas.org), with reference values computed "
    "by G+Smo and Zinc")

#: marks a test that reads ../shared/data (tests taking the ``shared_data``
#: fixture are marked by the collection hook below)
requires_shared = pytest.mark.shared_data


def shared_params(rows):
    """Parameter rows computed from the shared data, or one skipped row without it."""
    rows = list(rows)
    if HAVE_SHARED:
        return rows
    return [pytest.param(None, marks=requires_shared, id="no-shared-data")]


def pytest_configure(config):
    config.addinivalue_line("markers", "shared_data: needs the reference data in "
                                       "../shared/data (skipped without it)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(requires_shared)


def skip_without_shared():
    """Skip the calling test (with :data:`SHARED_REASON`) when the data are absent."""
    if not HAVE_SHARED:
        pytest.skip(SHARED_REASON)


def pytest_runtest_setup(item):
    if item.get_closest_marker("shared_data") is not None:
        skip_without_shared()


def pytest_terminal_summary(terminalreporter):
    if HAVE_SHARED:
        return
    n = sum(1 for r in terminalreporter.stats.get("skipped", [])
            if SHARED_REASON in str(getattr(r, "longrepr", "")))
    terminalreporter.write_line(
        f"{n} tests skipped: no reference data folder {SHARED} (see the README's "
        "'Reference data' section); every other test ran")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    skip_without_shared()
    return SHARED
