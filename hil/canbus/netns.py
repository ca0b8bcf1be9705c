"""Private network namespaces for udp_multicast: multicast must never leave a namespace holding only ``lo``.

Note: ``/sys/class/net`` is not a reliable view here: after ``unshare -n`` it still lists the interfaces of
the namespace that mounted sysfs. :func:`is_private_netns` asks the kernel for the calling thread's own
namespace instead (``socket.if_nameindex()``).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import socket
import subprocess

from hil.errors import BusError

__all__ = ["is_private_netns", "enter_private_netns", "can_create_netns", "LO_SETUP"]

CLONE_NEWNET = 0x40000000

#: the commands that make ``lo`` carry IPv4 multicast in a fresh namespace
LO_SETUP: tuple[tuple[str, ...], ...] = (
    ("ip", "link", "set", "lo", "up"),
    ("ip", "link", "set", "lo", "multicast", "on"),
    ("ip", "route", "add", "224.0.0.0/4", "dev", "lo"),
)


def is_private_netns() -> bool:
    """True if the calling thread's network namespace has no interface but ``lo``."""
    try:
        return [name for _, name in socket.if_nameindex()] == ["lo"]
    except OSError:
        return False


def enter_private_netns() -> None:
    """Move the calling thread into a new network namespace and route IPv4 multicast over its ``lo``.

    Uses ``unshare(CLONE_NEWNET)`` (needs root or CAP_SYS_ADMIN), then runs :data:`LO_SETUP` with ``ip``.
    Only the calling thread and what it starts afterwards (threads, subprocesses) are moved: call it
    before starting threads. Raises BusError saying why when it is not possible.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise BusError(f"cannot create a private network namespace: unshare(CLONE_NEWNET) failed: "
                       f"{os.strerror(err)} (needs root or CAP_SYS_ADMIN)")
    if shutil.which("ip") is None:
        raise BusError("cannot set up the private network namespace: the 'ip' command (iproute2) is missing")
    for cmd in LO_SETUP:
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=False)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise BusError(f"cannot set up the private network namespace: {' '.join(cmd)}: {exc}") from None
        if r.returncode != 0:
            msg = (r.stderr or r.stdout).strip().replace("\n", " ")
            raise BusError(f"cannot set up the private network namespace: {' '.join(cmd)}: {msg}")
    if not is_private_netns():
        raise BusError("entered a new network namespace but it holds more than lo")


def can_create_netns() -> bool:
    """True if a private network namespace can be created (probe: ``unshare -n true`` in a child)."""
    try:
        return subprocess.run(["unshare", "-n", "true"], capture_output=True, timeout=10,
                              check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False
