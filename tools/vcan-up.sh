#!/bin/sh
# Create and bring up a virtual CAN interface (default vcan0). Idempotent. Needs root: sudo tools/vcan-up.sh [name]
# Exit codes: 0 up, 1 usage/permission, 2 the kernel has no (v)CAN support.
set -u
IF="${1:-vcan0}"

no_can() {
    echo "error: this kernel has no SocketCAN/vcan support ($1)." >&2
    echo "  Install the modules (e.g. apt-get install linux-modules-extra-\$(uname -r)) or use a kernel with" >&2
    echo "  CONFIG_CAN, CONFIG_CAN_RAW, CONFIG_CAN_VCAN; or run without vcan: --bus udp_multicast:239.74.163.2" >&2
    echo "  inside a private network namespace (tools/run-tests.sh does that), or 'hil run --bus auto'." >&2
    exit 2
}

if ! command -v ip >/dev/null 2>&1; then
    echo "error: the 'ip' command (iproute2) is missing" >&2
    exit 1
fi

if ip link show "$IF" >/dev/null 2>&1; then
    ip link set up "$IF" || { echo "error: cannot bring $IF up (run as root: sudo $0 $IF)" >&2; exit 1; }
    echo "$IF is up (already existed)"
    exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "error: creating $IF needs root: sudo $0 $IF" >&2
    exit 1
fi

if command -v modprobe >/dev/null 2>&1; then
    modprobe -a can can_raw vcan 2>/dev/null || true   # may be built in, or missing (checked below)
fi

if ! out=$(ip link add dev "$IF" type vcan 2>&1); then
    case "$out" in
        *"Unknown device type"*|*"not supported"*|*"Operation not supported"*) no_can "ip link add type vcan: $out" ;;
    esac
    echo "error: ip link add dev $IF type vcan: $out" >&2
    exit 1
fi
ip link set up "$IF" || { echo "error: cannot bring $IF up" >&2; exit 1; }
echo "$IF created and up"
