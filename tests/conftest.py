"""Fixtures for the whole suite, and the self-contained mode CI runs in a bare copy.

``public_fixtures`` is ``tests/fixtures/public``: small extracts of the public OSM, SRTM and
GTFS files and the ADVISOR bus cycles, laid out like a public data folder (origin and
licences in its ``ORIGIN.md``). No test reads anything outside the repository.

With ``BUSENERGY_SELF_CONTAINED=1`` (``scripts/check_self_contained.sh``, run by
``make test``) the session refuses to start unless the package under test is the one in
this tree, no ``../shared`` lies beside it and no public data folder can be found; and it
fails if any test was skipped, so a test that quietly needs outside data cannot pass by
skipping.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"
SELF_CONTAINED = os.environ.get("BUSENERGY_SELF_CONTAINED", "") == "1"

_skipped: list[str] = []


@pytest.fixture(scope="session")
def public_fixtures() -> Path:
    """The in-repository public data extracts (``tests/fixtures/public``)."""
    return FIXTURES / "public"


def pytest_configure(config: pytest.Config) -> None:
    if not SELF_CONTAINED:
        return
    import busenergy
    from busenergy.errors import SimulationError
    from busenergy.sim.geo.builtin import public_data_dir

    root = config.rootpath.resolve()
    problems = []
    pkg = Path(busenergy.__file__).resolve()
    if root not in pkg.parents:
        problems.append(f"busenergy is imported from {pkg}, not from {root}")
    if (root.parent / "shared").exists():
        problems.append(f"{root.parent / 'shared'} exists beside the repository")
    if os.environ.get("BUSENERGY_PUBLIC_DATA"):
        problems.append("BUSENERGY_PUBLIC_DATA is set")
    try:
        found = public_data_dir()
    except SimulationError:
        pass
    else:
        problems.append(f"a public data folder is reachable: {found}")
    if problems:
        raise pytest.UsageError("self-contained run is not self-contained: " + "; ".join(problems))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # an expected failure (xfail) is reported as skipped too: it is a known gap written down
    # in its test, not a test that quietly needs outside data
    if SELF_CONTAINED and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        _skipped.append(f"{report.nodeid}: {reason}")


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if SELF_CONTAINED and _skipped:
        terminalreporter.section("skipped in a self-contained run (not allowed)", red=True)
        for line in _skipped:
            terminalreporter.write_line(line)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if SELF_CONTAINED and _skipped and exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
