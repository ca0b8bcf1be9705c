#!/bin/sh
# One-time host set-up for the vcan guest (idempotent; needs root for apt-get):
# Debian packages by name, then the guest's initramfs (built only when missing or the kernel changed).
#   usage: tools/vcan-vm/setup.sh            env: LAB (default out/vcan), KVER (default: newest installed)
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
PACKAGES="qemu-system-x86 linux-image-amd64 busybox-static can-utils iproute2 kmod cpio"
missing=""
command -v qemu-system-x86_64 >/dev/null 2>&1 || missing=1
command -v candump >/dev/null 2>&1 || missing=1
command -v tc >/dev/null 2>&1 || missing=1
[ -x /bin/busybox ] || missing=1
ls /boot/vmlinuz-* >/dev/null 2>&1 || missing=1
if [ -n "$missing" ]; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "error: the vcan guest needs the Debian packages $PACKAGES; run as root: sudo $0" >&2
        exit 2
    fi
    echo "vcan-vm: installing $PACKAGES"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    # shellcheck disable=SC2086
    apt-get install -y -qq --no-install-recommends $PACKAGES >/dev/null
fi
exec "$HERE/build-initramfs.sh"
