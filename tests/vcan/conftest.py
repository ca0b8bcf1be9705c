"""Fixtures for the SocketCAN tests (``vcan`` marker): they need the real kernel CAN stack.

They run where ``HIL_TEST_BUS`` is ``socketcan:CHANNEL`` (``make test-vcan`` in its QEMU guest, or
``tools/run-tests.sh`` on a host with vcan0) and skip, saying so, on any other bus (udp_multicast in the
private network namespace has no kernel CAN). ``make test-vcan`` prints how many of them ran, from the JUnit XML.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator

import pytest

from tests.conftest import BUS_ENV

SPEC = os.environ.get(BUS_ENV, "").strip()
ON_SOCKETCAN = SPEC.startswith("socketcan:")
CHANNEL = SPEC.partition(":")[2] if ON_SOCKETCAN else "vcan0"
IS_ROOT = os.geteuid() == 0

needs_socketcan = pytest.mark.skipif(
    not ON_SOCKETCAN, reason=f"SocketCAN behaviour: needs {BUS_ENV}=socketcan:vcan0 (this session's bus is "
                             f"{SPEC or 'unset'}); `make test-vcan` runs these in a guest kernel with vcan0")
needs_root = pytest.mark.skipif(not IS_ROOT, reason="creates its own vcan interface: needs root (CAP_NET_ADMIN)")


def ip(*args: str) -> str:
    """Run ``ip ARGS`` (iproute2); fails the test with ip's own message."""
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, f"ip {' '.join(args)}: {r.stderr.strip()}"
    return r.stdout


@pytest.fixture
def scratch_vcan() -> Iterator[Callable[..., str]]:
    """Make vcan interfaces of this test's own (``make(name, up=True)``), deleted afterwards."""
    made: list[str] = []

    def make(name: str, up: bool = True) -> str:
        subprocess.run(["ip", "link", "del", name], capture_output=True, timeout=30)
        ip("link", "add", "dev", name, "type", "vcan")
        made.append(name)
        if up:
            ip("link", "set", "up", name)
        return name

    yield make
    for name in made:
        subprocess.run(["ip", "link", "del", name], capture_output=True, timeout=30)
