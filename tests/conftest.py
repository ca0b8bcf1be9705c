"""Suite-wide fixtures: the cross-process CAN bus the ``bus`` tests run on.

``HIL_TEST_BUS`` names the bus (set by ``make test`` / ``tools/run-tests.sh``): ``socketcan:vcan0`` where
vcan0 exists, else ``udp_multicast:239.74.163.2`` inside a private network namespace that holds only ``lo``.
Without it a bus test FAILS (never skips: a skipped bus test in CI would hide that nothing was tested).

Each bus a test asks for gets its own UDP port on udp_multicast (random 40000-49999, never reused within
the session), so tests and runs never hear each other's frames; on socketcan the channel is used as is.
"""

from __future__ import annotations

import os
import random
from collections.abc import Callable

import pytest

from hil.control import controller_names

#: the tests' parametrisation over controllers: the registry's built-in ones (read before any test
#: registers a plugin controller of its own)
CONTROLLERS = controller_names()

BUS_ENV = "HIL_TEST_BUS"
PORT_RANGE = (40000, 49999)

_used_ports: set[int] = set()
_rng = random.SystemRandom()


def _base_bus_spec() -> str:
    """``HIL_TEST_BUS`` checked for use; fails the calling test with what to do when it is not usable."""
    spec = os.environ.get(BUS_ENV, "").strip()
    if not spec:
        pytest.fail(f"{BUS_ENV} is not set: this bus test needs a cross-process CAN bus. Run the suite with "
                    f"`make test` (tools/run-tests.sh), which runs it on vcan0 where that exists and inside "
                    f"a private network namespace on udp_multicast otherwise.", pytrace=False)
    from hil.canbus import netns
    from hil.canbus.bus import parse_bus_spec
    from hil.errors import HilError

    try:
        parsed = parse_bus_spec(spec)
    except HilError as exc:
        pytest.fail(f"{BUS_ENV}={spec!r} is not a usable bus spec: {exc}", pytrace=False)
    if parsed.interface == "udp_multicast" and not netns.is_private_netns():
        pytest.fail(f"{BUS_ENV}={spec!r}: udp_multicast may only run inside a private network namespace "
                    f"holding only lo; run the suite with `make test` (tools/run-tests.sh) instead",
                    pytrace=False)
    return spec


def _unique_port() -> int:
    lo, hi = PORT_RANGE
    if len(_used_ports) > (hi - lo) // 2:
        raise RuntimeError("ran out of test bus ports")
    while True:
        port = _rng.randint(lo, hi)
        if port not in _used_ports:
            _used_ports.add(port)
            return port


def bus_spec_for(base: str) -> str:
    """A ``--bus`` spec of its own on ``base``: a fresh port on udp_multicast, the channel otherwise."""
    from hil.canbus.bus import BusSpec, parse_bus_spec

    parsed = parse_bus_spec(base)
    if parsed.interface != "udp_multicast":
        return base
    return str(BusSpec(parsed.interface, parsed.channel, {**parsed.kwargs, "port": _unique_port()}))


@pytest.fixture(scope="session")
def new_bus_spec() -> Callable[[], str]:
    """A factory of buses of their own (see the module docstring), for fixtures and tests that run the pair
    more than once; fails, not skips, without ``HIL_TEST_BUS``."""
    base = _base_bus_spec()
    return lambda: bus_spec_for(base)


@pytest.fixture
def bus_spec(new_bus_spec: Callable[[], str]) -> str:
    """This test's own bus; fails, not skips, without ``HIL_TEST_BUS``."""
    return new_bus_spec()


TIMEOUT_SCALE_ENV = "HIL_TEST_TIMEOUT_SCALE"


def time_scale() -> float:
    """How much slower than a host this session's machine is (``HIL_TEST_TIMEOUT_SCALE``, default 1).

    ``make test-vcan`` sets it for the emulated guest, where Python starts 25-30x slower; it stretches
    pytest-timeout limits and the tests' own waits for a process to come up, never a timing assertion.
    """
    try:
        return max(1.0, float(os.environ.get(TIMEOUT_SCALE_ENV, "1") or 1))
    except ValueError:
        raise pytest.UsageError(f"{TIMEOUT_SCALE_ENV} must be a number, got "
                                f"{os.environ[TIMEOUT_SCALE_ENV]!r}") from None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    scale = time_scale()
    if scale == 1.0:
        return
    default = float(config.getini("timeout") or 0)
    for item in items:
        mark = item.get_closest_marker("timeout")
        base = float(mark.args[0] if mark and mark.args else (mark.kwargs.get("timeout", default) if mark
                                                             else default))
        if base > 0:
            item.add_marker(pytest.mark.timeout(base * scale), append=False)


@pytest.fixture(scope="session", autouse=True)
def _bus_in_junit(record_testsuite_property: Callable[[str, object], None]) -> None:
    """The bus this session ran on, as a property of the JUnit XML (``make test-vcan`` reads it back)."""
    record_testsuite_property("hil_test_bus", os.environ.get(BUS_ENV, ""))
