#!/usr/bin/env bash
# Exit 0 when this host can run the vcan tests directly, 1 when it cannot (use scripts/vcan-vm.sh).
#
#   scripts/has-vcan.sh [--check-only]
#
# "Can run" means vcan0 exists and is a CAN interface (link type 280). When vcan0 is missing,
# the script tries to create vcan0..vcan3 (modprobe vcan; ip link add ... type vcan; mtu 72 up),
# which needs root and a kernel with CAN support; --check-only skips that and only looks.
# Existing vcan0..vcan3 that are down are brought up (mtu 72) when possible.
set -u

CHECK_ONLY=0
[ "${1:-}" = "--check-only" ] && CHECK_ONLY=1

is_can() { [ "$(cat "/sys/class/net/$1/type" 2>/dev/null)" = "280" ]; }
is_up() {  # IFF_UP in the interface flags
    local flags
    flags="$(cat "/sys/class/net/$1/flags" 2>/dev/null)" || return 1
    [ $(( flags & 1 )) -eq 1 ]
}

if ! is_can vcan0; then
    [ "$CHECK_ONLY" = 1 ] && exit 1
    command -v ip >/dev/null 2>&1 || exit 1
    modprobe vcan 2>/dev/null || true
    ip link add dev vcan0 type vcan 2>/dev/null || exit 1
fi

if [ "$CHECK_ONLY" = 0 ] && command -v ip >/dev/null 2>&1; then
    for i in 0 1 2 3; do
        is_can "vcan$i" || ip link add dev "vcan$i" type vcan 2>/dev/null || continue
        if ! is_up "vcan$i"; then
            ip link set "vcan$i" mtu 72 2>/dev/null || true
            ip link set "vcan$i" up 2>/dev/null || true
        fi
    done
fi

# usable = a CAN interface that is up
is_can vcan0 && is_up vcan0
