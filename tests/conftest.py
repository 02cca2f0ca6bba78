"""Shared fixtures."""

from __future__ import annotations

import pytest

from core.params import Manipulator, testbed


@pytest.fixture(scope="session")
def manip() -> Manipulator:
    return testbed()


#: every test module's kind, a pytest marker (``./dev test -m unit``; README "The two commands"):
#: ``unit`` pure computation (core, codecs, configuration), ``sim`` the simulated devices
#: (CAN and UDP on loopback, the simulated testbed in process), ``server`` the console's API,
#: its processes and command-line tools, ``browser`` the page in Chromium.
KINDS = {
    "unit": (
        "test_control",
        "test_cosserat",
        "test_device_config",
        "test_fbg_model",
        "test_fbg_sensing",
        "test_params",
        "test_refusals",
        "test_run_summary",
        "test_replay",
        "test_rigid_link",
        "test_so3",
        "test_typedefs",
    ),
    "sim": (
        "test_cia402_protocol",
        "test_devices_closed_loop",
        "test_doctor",
        "test_drive_faults",
        "test_force",
        "test_hyperion",
        "test_interrogator",
        "test_loop_interlocks",
        "test_operations",
        "test_roles_contract",
        "test_scenarios_sim",
        "test_steering",
    ),
    "server": (
        "test_cli",
        "test_console_api",
        "test_docs",
        "test_fuzz_operations",
        "test_operations_api",
        "test_recordings",
        "test_recovery",
        "test_routes",
        "test_security",
        "test_server",
        "test_server_plan",
        "test_server_process",
        "test_viser_bridge",
    ),
    "browser": ("test_browser", "test_browser_views"),
}
_KIND_OF = {module: kind for kind, modules in KINDS.items() for module in modules}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Each test gets its module's kind as a marker; a module not in :data:`KINDS` is an
    error (a new test module says what it needs)."""
    for item in items:
        mod = getattr(item, "module", None)
        module = mod.__name__.rsplit(".", 1)[-1] if mod else ""
        kind = _KIND_OF.get(module)
        if kind is None:
            raise pytest.UsageError(
                f"tests/{module}.py has no kind: add it to KINDS in tests/conftest.py "
                "(unit, sim, server or browser)"
            )
        item.add_marker(getattr(pytest.mark, kind))
