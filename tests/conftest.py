"""Shared test setup: one temporary build dir per session, and the system packages tests need.

Every generated artefact of a test session goes to one temporary build dir; the compile cache
lives there too, so tests that compile the same model share one build.

System packages (README, "Requirements"):

- A C compiler is required: without one the session stops at once with one line saying what to
  install, instead of failing most tests one by one.
- A Vulkan driver is optional: tests marked ``needs_vulkan`` (the headless Rerun viewer) are
  skipped where none is installed, each by name with the reason. ``TOOLKIT_REQUIRE_VULKAN=1``
  (set by ``.ci/run``) turns that skip into a failure, so CI cannot lose them silently.
"""

import os

import pytest

#: Set to 1 to make a missing Vulkan driver fail the tests that need one instead of skipping.
REQUIRE_VULKAN = "TOOLKIT_REQUIRE_VULKAN"


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "needs_vulkan: renders with the headless Rerun viewer (needs a Vulkan "
        f"driver); skipped with the reason where none is installed, failed if {REQUIRE_VULKAN}=1")


def pytest_sessionstart(session):
    from toolkit.codegen import find_compiler
    from toolkit.errors import CodegenError

    try:
        find_compiler()
    except CodegenError as exc:
        pytest.exit(f"the test suite compiles models to C: {exc}", returncode=3)


def pytest_collection_modifyitems(items):
    """Run the files holding ``slow`` tests first, each file's tests in their order: with
    ``--dist loadfile --no-loadscope-reorder`` (``make test``) a worker takes whole files in this
    order, so the long ones start at once instead of leaving one worker alone on them at the
    end (each file's module fixtures are built once, on the one worker that runs the file)."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow_files)


def vulkan_problem() -> str | None:
    """Why the headless viewer cannot render here (None if it can); fails the test instead when
    ``TOOLKIT_REQUIRE_VULKAN=1``."""
    from toolkit.viz.rerun import renderer_problem

    problem = renderer_problem()
    if problem and os.environ.get(REQUIRE_VULKAN) == "1":
        pytest.fail(f"{REQUIRE_VULKAN}=1 but {problem}", pytrace=False)
    return problem


def pytest_runtest_setup(item):
    if item.get_closest_marker("needs_vulkan") is not None:
        problem = vulkan_problem()
        if problem:
            pytest.skip(f"{item.name}: {problem}")


@pytest.fixture(scope="session")
def vulkan() -> bool:
    """True if the headless viewer can render here (see :func:`vulkan_problem`)."""
    return vulkan_problem() is None


@pytest.fixture(scope="session", autouse=True)
def build_dir(tmp_path_factory):
    """Point ``TOOLKIT_BUILD_DIR`` at a session-wide temporary folder (unless CI set one)."""
    old = os.environ.get("TOOLKIT_BUILD_DIR")
    path = tmp_path_factory.mktemp("build") if not old else None
    if path is not None:
        os.environ["TOOLKIT_BUILD_DIR"] = str(path)
    yield path or old
    if old is None:
        os.environ.pop("TOOLKIT_BUILD_DIR", None)
