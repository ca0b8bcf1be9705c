#!/bin/sh
# The README's test command (via `make test`). Bus tests need a cross-process CAN bus:
#  - where vcan0 exists, the bus tests run on it (socketcan) in this network namespace;
#  - always, the whole suite then runs inside a private network namespace that holds only `lo`,
#    where python-can's udp_multicast carries frames between processes (nothing leaves it).
set -eu
cd "$(dirname "$0")/.."
PYTEST="$(pwd)/.venv/bin/pytest"

if [ -n "${HIL_IN_NETNS:-}" ]; then
    exec "$PYTEST" "$@"
fi

if ip link show vcan0 >/dev/null 2>&1; then
    echo "== vcan0 found: bus tests on socketcan:vcan0"
    HIL_TEST_BUS=socketcan:vcan0 "$PYTEST" -m bus "$@"
fi

if ! unshare -n true 2>/dev/null; then
    echo "error: cannot create a private network namespace (unshare -n needs root or user namespaces);" \
         "bus tests cannot run without vcan0 or a namespace" >&2
    exit 2
fi
echo "== bus tests on udp_multicast inside a private network namespace (lo only)"
exec unshare -n -- sh -c '
    ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo || exit 3
    HIL_IN_NETNS=1 HIL_TEST_BUS=udp_multicast:239.74.163.2 exec "$0" "$@"' "$PYTEST" "$@"
