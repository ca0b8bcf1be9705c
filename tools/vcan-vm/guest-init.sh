#!/bin/sh
# PID 1 in the guest (root: the host's / read-only under a tmpfs overlay; $lab: the host's writable share).
# Creates vcan0 with the project's tools/vcan-up.sh, runs $lab/job/cmd.sh, writes its exit status, powers off.
export LAB="${lab:?no lab= on the kernel command line}"
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export HOME=/tmp/vcan-guest-home LANG=C.UTF-8
mkdir -p "$HOME" /dev/pts /dev/shm
mount -t devpts devpts /dev/pts 2>/dev/null
mount -t tmpfs tmpfs /dev/shm 2>/dev/null
ip link set lo up
rc=97
if sh "$(dirname "$0")/../vcan-up.sh" vcan0; then
    modprobe -a can-bcm 2>/dev/null
    echo "guest: $(uname -r), up $(cut -d' ' -f1 /proc/uptime) s; $(ip -br link show vcan0)"
    rc=98
    if [ -f "$LAB/job/cmd.sh" ]; then
        sh "$LAB/job/cmd.sh" > "$LAB/job/output.log" 2>&1 < /dev/null
        rc=$(cat "$LAB/job/rc.tmp" 2>/dev/null || echo 98)
    fi
fi
echo "$rc" > "$LAB/job/rc"
sync
echo "guest: done, rc $rc, up $(cut -d' ' -f1 /proc/uptime) s"
# the host's poweroff is systemd's; busybox's -f is the reboot(POWER_OFF) syscall itself
/bin/busybox poweroff -f
echo o > /proc/sysrq-trigger
while :; do sleep 1; done
