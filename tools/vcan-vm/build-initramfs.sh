#!/bin/bash
# Build the guest's initramfs: busybox-static + the modules that mount a virtio-9p root under an overlay,
# and an /init that mounts the host's / read-only (tmpfs overlay on top) and the writable share $LAB, then
# switch_roots to tools/vcan-vm/guest-init.sh. Skipped when $LAB/initramfs-$KVER.cpio.gz is newer than this file.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
LAB=${LAB:-$REPO/out/vcan}
KVER=${KVER:-$(ls /lib/modules | sort -V | tail -1)}
OUT=$LAB/initramfs-$KVER.cpio.gz
mkdir -p "$LAB"
if [ -s "$OUT" ] && [ "$OUT" -nt "$0" ]; then
    echo "vcan-vm: initramfs $OUT is up to date"
    exit 0
fi
W=$(mktemp -d "$LAB/initramfs.XXXXXX")
trap 'rm -rf "$W"' EXIT

mkdir -p "$W"/{bin,dev,proc,sys,mnt/root,lib/modules}
cp /bin/busybox "$W/bin/busybox"
for a in $(/bin/busybox --list); do [ "$a" = busybox ] || ln -s busybox "$W/bin/$a"; done

# Modules in load order, deps first. One `modprobe --show-depends` per module (with several names it takes
# the rest as module parameters); plain modinfo dependencies gave "unknown symbol".
: > "$W/modules.order"
for target in virtio_pci 9pnet_virtio 9p overlay; do
    modprobe -S "$KVER" --show-depends "$target" | while read -r kind f _; do
        [ "$kind" = insmod ] || continue            # "builtin X" lines need nothing
        m=$(basename "$f"); m=${m%%.ko*}
        grep -qx "$m" "$W/modules.order" && continue
        case "$f" in
            *.ko.xz)  xz -dc "$f"    > "$W/lib/modules/$m.ko";;
            *.ko.zst) zstd -dcq "$f" > "$W/lib/modules/$m.ko";;
            *.ko.gz)  gzip -dc "$f"  > "$W/lib/modules/$m.ko";;
            *)        cp "$f" "$W/lib/modules/$m.ko";;
        esac
        echo "$m" >> "$W/modules.order"
    done
done

cat > "$W/init" <<'INIT'
#!/bin/sh
# initramfs /init. Kernel command line (arrives as environment): lab=DIR guestinit=SCRIPT [initdebug]
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
fail() { echo "initramfs: $1"; grep -qw initdebug /proc/cmdline && exec sh; echo o > /proc/sysrq-trigger; sleep 5; }
for m in $(cat /modules.order); do insmod "/lib/modules/$m.ko" || echo "initramfs: insmod $m failed"; done
mkdir -p /lower /upper
# the host's / read-only; cache=loose makes Python's many stat()/open() calls cheap
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=loose,ro hostroot /lower \
    || fail "mounting the host root failed"
# guest root = overlay(host root, tmpfs): every host path at its own path, guest writes vanish at power-off.
# (No tmpfs over /tmp: it would hide a checkout that lives under the host's /tmp.)
mount -t tmpfs -o mode=755 tmpfs /upper && mkdir -p /upper/u /upper/w
mount -t overlay -o lowerdir=/lower,upperdir=/upper/u,workdir=/upper/w overlay /mnt/root || fail "overlay failed"
mount -t tmpfs tmpfs /mnt/root/run
mkdir -p "/mnt/root$lab"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=none lab "/mnt/root$lab" \
    || fail "mounting the lab share failed"
# busybox `mount --move` fails silently; `-o move` works
mount -o move /proc /mnt/root/proc
mount -o move /sys /mnt/root/sys
mount -o move /dev /mnt/root/dev
exec switch_root /mnt/root /bin/sh "$guestinit"
INIT
chmod +x "$W/init"
(cd "$W" && find . | cpio -o -H newc --quiet | gzip -1) > "$OUT.tmp" && mv "$OUT.tmp" "$OUT"
echo "vcan-vm: built $OUT ($(stat -c %s "$OUT") bytes; modules: $(tr '\n' ' ' < "$W/modules.order"))"
