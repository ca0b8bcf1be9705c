#!/bin/bash
# usage: tools/vcan-vm/run-in-vm.sh 'shell command'
# Runs the command as root in a QEMU guest (Debian's kernel, software emulation) that has vcan0 up, with
# the host's / visible read-only at the same paths and $LAB writable; same working directory and PATH as
# here. Exit status = the command's; 124 when VM_TIMEOUT killed the guest, 125 when it left no status.
# env: LAB (default out/vcan), VM_TIMEOUT (s, default 720), SMP (2), MEM (2G), KVER, KAPPEND (initdebug)
set -uo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
LAB=${LAB:-$REPO/out/vcan}
case "$LAB" in /*) ;; *) LAB=$PWD/$LAB;; esac
KVER=${KVER:-$(ls /lib/modules | sort -V | tail -1)}
VM_TIMEOUT=${VM_TIMEOUT:-720}; SMP=${SMP:-2}; MEM=${MEM:-2G}
INITRD=$LAB/initramfs-$KVER.cpio.gz
LAB=$LAB KVER=$KVER "$HERE/build-initramfs.sh" >&2 || exit 2
mkdir -p "$LAB/job"
rm -f "$LAB/job/rc" "$LAB/job/rc.tmp" "$LAB/job/output.log"
printf '%s\n' "$*" > "$LAB/job/user.sh"
{ printf 'export PATH=%q\n' "$PATH"
  printf 'cd %q || exit 1\n' "$PWD"
  printf 'bash %q; echo $? > %q\n' "$LAB/job/user.sh" "$LAB/job/rc.tmp"; } > "$LAB/job/cmd.sh"
start=$(date +%s%N)
# TCG: this machine's /dev/kvm cannot run a stock kernel. The console goes to $LAB/job/console.log.
timeout -k 10 "$VM_TIMEOUT" qemu-system-x86_64 -accel tcg,thread=multi -cpu max -m "$MEM" -smp "$SMP" \
    -kernel "/boot/vmlinuz-$KVER" -initrd "$INITRD" \
    -append "console=ttyS0 panic=-1 quiet loglevel=3 lab=$LAB guestinit=$HERE/guest-init.sh ${KAPPEND:-}" \
    -display none -no-reboot -serial "file:$LAB/job/console.log" -monitor none -nodefaults -no-user-config \
    -fsdev local,id=r,path=/,security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=r,mount_tag=hostroot \
    -fsdev local,id=l,path="$LAB",security_model=none \
    -device virtio-9p-pci,fsdev=l,mount_tag=lab < /dev/null &
qpid=$!
trap 'kill "$qpid" 2>/dev/null' INT TERM EXIT
wait "$qpid"; qrc=$?
echo "vcan-vm: guest wall $(( ($(date +%s%N) - start) / 1000000 )) ms (qemu exit $qrc, load $(cut -d' ' -f1-3 /proc/loadavg))" >&2
[ "$qrc" -eq 124 ] && { echo "vcan-vm: the guest ran over VM_TIMEOUT=${VM_TIMEOUT} s and was killed" >&2; exit 124; }
[ -f "$LAB/job/rc" ] || { echo "vcan-vm: the guest left no exit status (see $LAB/job/console.log)" >&2; exit 125; }
exit "$(cat "$LAB/job/rc")"
