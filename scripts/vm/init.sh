#!/bin/busybox sh
# PID 1 of the canest vcan VM (copied into the initramfs as /init by scripts/vcan-vm.sh).
#
# 1. loads the kernel modules listed in /etc/vcan-vm/modules (virtio, 9p, CAN, vcan),
# 2. mounts the host's root over 9p at /mnt and proc/sys/dev into it,
# 3. creates vcan0..vcan3 (mtu 72 = CAN FD), up,
# 4. runs the job script the host wrote ($canest_run/job.sh) chrooted into /mnt,
# 5. writes the job's exit status to $canest_run/status on the shared filesystem, prints a
#    marker line on the console and powers off.
#
# The host passes the run directory on the kernel command line as canest_run=/path (the kernel
# hands unknown name=value parameters to init as environment variables).

/bin/busybox mkdir -p /proc /sys /dev /mnt /tmp /sbin /usr/bin /usr/sbin /run
/bin/busybox --install -s
export PATH=/sbin:/bin:/usr/sbin:/usr/bin

mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev 2>/dev/null
exec </dev/console >/dev/console 2>&1
# Keep the job's output byte-identical to what it writes (no \n -> \r\n on the serial line).
stty -onlcr 2>/dev/null

say() { echo "[vcan-vm] $*"; }
halt() {
    sync
    poweroff -f
    # poweroff should not return; if it does, PID 1 exiting panics the kernel, which
    # reboots (panic=-1) and QEMU exits (-no-reboot).
    exit 1
}
die() {
    say "FATAL: $*"
    if [ -n "$RUN" ] && [ -d "/mnt$RUN" ]; then echo 125 >"/mnt$RUN/status"; fi
    echo "CANEST-VM-EXIT-STATUS=125"
    halt
}

RUN="${canest_run:-}"
if [ -z "$RUN" ]; then
    for arg in $(cat /proc/cmdline); do
        case "$arg" in canest_run=*) RUN="${arg#canest_run=}" ;; esac
    done
fi
[ -n "$RUN" ] || die "no canest_run=... on the kernel command line"

# --- kernel modules (dependency order, computed on the host) ---------------------------------
if [ -f /etc/vcan-vm/modules ]; then
    while read -r mod; do
        [ -n "$mod" ] || continue
        insmod "/lib/vcan-vm-modules/$mod" 2>/tmp/insmod.err \
            || grep -q 'File exists' /tmp/insmod.err \
            || say "warning: insmod $mod failed: $(cat /tmp/insmod.err)"
    done </etc/vcan-vm/modules
fi

# --- host root over 9p ----------------------------------------------------------------------
mount -t 9p -o "trans=virtio,version=9p2000.L,msize=262144${canest_9p_opts:+,$canest_9p_opts}" \
    hostroot /mnt || die "cannot mount the host root over 9p"
[ -f "/mnt$RUN/job.sh" ] || die "job script /mnt$RUN/job.sh not found on the shared filesystem"

mount -t proc proc /mnt/proc || die "mount /mnt/proc"
mount -t sysfs sys /mnt/sys || die "mount /mnt/sys"
mount -t devtmpfs dev /mnt/dev 2>/dev/null || mount -o bind /dev /mnt/dev || die "mount /mnt/dev"
mkdir -p /mnt/dev/pts /mnt/dev/shm
mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts /mnt/dev/pts 2>/dev/null
mount -t tmpfs -o mode=1777 shm /mnt/dev/shm 2>/dev/null
# /tmp: a VM-local tmpfs (9p cannot truncate/stat files that were unlinked while open, which
# pytest's output capture does), with the host /tmp entries listed in $RUN/keep-tmp (the
# caller's checkout, venv, ... when they live under /tmp) bind-mounted back from the host.
# A "*" line keeps the whole host /tmp.
keep="$(cat "/mnt$RUN/keep-tmp" 2>/dev/null)"
if [ "$keep" != "*" ]; then
    mkdir -p /hosttmp
    mount -o bind /mnt/tmp /hosttmp || die "bind-mount of the host /tmp"
    mount -t tmpfs -o mode=1777 tmpfs /mnt/tmp || die "mount tmpfs on /mnt/tmp"
    for name in $keep; do
        if [ -d "/hosttmp/$name" ]; then
            mkdir -p "/mnt/tmp/$name"
        elif [ -e "/hosttmp/$name" ]; then
            : >"/mnt/tmp/$name"
        else
            continue
        fi
        mount -o bind "/hosttmp/$name" "/mnt/tmp/$name" || die "bind-mount of /tmp/$name"
    done
fi

# --- networking: lo and the CAN buses -------------------------------------------------------
hostname canest-vm 2>/dev/null
ip link set lo up 2>/dev/null
for i in 0 1 2 3; do
    dev="vcan$i"
    if ! ip link add dev "$dev" type vcan 2>/dev/null; then
        # busybox ip could not do it: try the chroot's iproute2.
        chroot /mnt ip link add dev "$dev" type vcan 2>/dev/null \
            || chroot /mnt /sbin/ip link add dev "$dev" type vcan \
            || die "cannot create $dev (vcan module missing?)"
    fi
    ip link set "$dev" mtu 72 2>/dev/null || chroot /mnt ip link set "$dev" mtu 72 \
        || die "cannot set mtu 72 on $dev"
    ip link set "$dev" up 2>/dev/null || chroot /mnt ip link set "$dev" up \
        || die "cannot bring $dev up"
done
say "vcan0..vcan3 up (mtu 72); running the command"

# --- the job --------------------------------------------------------------------------------
# env -i: the job script restores the caller's environment itself.
env -i /bin/busybox chroot /mnt /bin/bash --noprofile --norc "$RUN/job.sh" </dev/null
rc=$?
echo "$rc" >"/mnt$RUN/status" || say "warning: could not write the status file"
sync
echo "CANEST-VM-EXIT-STATUS=$rc"
halt
