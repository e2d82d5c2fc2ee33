#!/usr/bin/env bash
# Run a command on real SocketCAN vcan interfaces inside a throw-away QEMU VM.
#
#   scripts/vcan-vm.sh [--timeout S] [--venv DIR] [--memory MB] [--smp N] [--rebuild] -- COMMAND ARGS...
#
# For hosts whose kernel has no CAN support. The VM boots the Debian kernel installed on this
# machine (package linux-image-amd64, not the running kernel) with a small busybox initramfs,
# mounts the host's / over 9p, chroots into it, creates vcan0..vcan3 (mtu 72, CAN FD) and runs
# COMMAND there in the caller's working directory with the caller's environment. COMMAND's
# stdout/stderr stream to this script's stdout; the script exits with COMMAND's exit status
# (124 on timeout, 125 when the VM itself failed).
#
# Needs root (apt-get install of missing packages; 9p passthrough keeps file ownership).
# See docs/vcan-vm.md.
set -euo pipefail

# Capture the caller's exported environment before this script changes anything.
CALLER_ENV="$(declare -px)"

SCRIPT_DIR="$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd)"
INIT_TEMPLATE="$SCRIPT_DIR/vm/init.sh"
BUILD_VERSION=3   # bump when the initramfs layout changes

TIMEOUT="${CANEST_VM_TIMEOUT:-1200}"
MEMORY="${CANEST_VM_MEMORY:-2048}"
# 1 vCPU: on this 2-core machine 2 vCPUs (multi-threaded TCG) made imports 2-3x slower.
SMP="${CANEST_VM_SMP:-1}"
CACHE_DIR="${CANEST_VM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/canest-vm}"
# cache=loose: the guest caches host file metadata/data (2x faster imports); writes still go
# straight through to the host. Set CANEST_VM_9P_OPTS=cache=none to see host changes live.
NINEP_OPTS="${CANEST_VM_9P_OPTS-cache=loose}"
VENV=""
REBUILD=0

# Modules wanted inside the VM, in load order. Dependencies are resolved with modinfo on the
# host; modules that are built into the kernel or absent in it are skipped.
WANTED_MODULES=(virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev virtio_pci
    netfs fscache 9pnet 9pnet_virtio 9p can can-raw can-dev vcan rng-core virtio-rng)

log() { echo "[vcan-vm] $*" >&2; }
die() { log "error: $*"; exit 125; }
usage() {
    sed -n '2,4p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2
    exit "${1:-2}"
}

while [ $# -gt 0 ]; do
    case "$1" in
        --timeout) TIMEOUT="${2:?--timeout needs seconds}"; shift 2 ;;
        --timeout=*) TIMEOUT="${1#*=}"; shift ;;
        --venv) VENV="${2:?--venv needs a directory}"; shift 2 ;;
        --venv=*) VENV="${1#*=}"; shift ;;
        --memory) MEMORY="${2:?}"; shift 2 ;;
        --memory=*) MEMORY="${1#*=}"; shift ;;
        --smp) SMP="${2:?}"; shift 2 ;;
        --smp=*) SMP="${1#*=}"; shift ;;
        --rebuild) REBUILD=1; shift ;;
        -h|--help) usage 0 ;;
        --) shift; break ;;
        *) log "unknown option: $1"; usage 2 ;;
    esac
done
[ $# -gt 0 ] || { log "no COMMAND given"; usage 2; }
[[ "$TIMEOUT" =~ ^[0-9]+$ ]] || die "--timeout must be a whole number of seconds"

# --- packages ---------------------------------------------------------------------------------
need_pkgs=()
command -v qemu-system-x86_64 >/dev/null || need_pkgs+=(qemu-system-x86)
# the initramfs needs a statically linked busybox (Debian's plain "busybox" is dynamic)
if ! { [ -x /bin/busybox ] && ! ldd /bin/busybox >/dev/null 2>&1; }; then need_pkgs+=(busybox-static); fi
find_kernel() {  # newest /boot/vmlinuz-<v> that has /lib/modules/<v>/kernel
    local k
    for k in $(ls /boot/vmlinuz-* 2>/dev/null | sed 's|^/boot/vmlinuz-||' | sort -V -r); do
        if [ -d "/lib/modules/$k/kernel" ]; then echo "$k"; return 0; fi
    done
    return 0
}
[ -n "$(find_kernel)" ] || need_pkgs+=(linux-image-amd64)
if [ ${#need_pkgs[@]} -gt 0 ]; then
    [ "$(id -u)" -eq 0 ] || die "missing packages (${need_pkgs[*]}) and not root to install them"
    log "installing ${need_pkgs[*]} ..."
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >&2 || die "apt-get update failed"
    apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >&2 \
        || die "apt-get install ${need_pkgs[*]} failed"
fi
[ "$(id -u)" -eq 0 ] || log "warning: not root; 9p passthrough needs root to write files as their owners"

# --- kernel: newest installed image that has its modules --------------------------------------
KVER="$(find_kernel)"
[ -n "$KVER" ] || die "no /boot/vmlinuz-<version> with matching /lib/modules/<version>"
KERNEL="/boot/vmlinuz-$KVER"
MODDIR="/lib/modules/$KVER"

# --- initramfs (cached, rebuilt when the kernel, busybox or the init template change) ---------
mkdir -p "$CACHE_DIR"
INITRD="$CACHE_DIR/initramfs-$KVER.cpio"
KEY="v$BUILD_VERSION $KVER $(stat -c '%s %Y' "$KERNEL" "$MODDIR/modules.dep" /bin/busybox | tr '\n' ' ')$(sha256sum "$INIT_TEMPLATE" | cut -d' ' -f1) ${WANTED_MODULES[*]}"

module_file() {  # name -> path of the .ko[.xz|.zst|.gz], empty when built in or absent
    local f
    f="$(modinfo -k "$KVER" -n "$1" 2>/dev/null || true)"
    case "$f" in /*) echo "$f" ;; *) ;; esac
}
module_deps() {  # name -> comma-separated dependencies
    modinfo -k "$KVER" -F depends "$1" 2>/dev/null | tr ',' ' ' || true
}

build_initramfs() {
    local stage order=() seen=" " m
    rm -rf "$CACHE_DIR"/build.*   # leftovers of an interrupted build (we hold the lock)
    stage="$(mktemp -d "$CACHE_DIR/build.XXXXXX")"
    mkdir -p "$stage"/{bin,etc/vcan-vm,lib/vcan-vm-modules,proc,sys,dev,mnt,tmp}
    cp /bin/busybox "$stage/bin/busybox"
    install -m 0755 "$INIT_TEMPLATE" "$stage/init"

    visit() {
        local name="$1" dep
        case "$seen" in *" $name "*) return ;; esac
        seen="$seen$name "
        for dep in $(module_deps "$name"); do visit "$dep"; done
        order+=("$name")
    }
    if command -v modinfo >/dev/null; then
        for m in "${WANTED_MODULES[@]}"; do visit "$m"; done
    else
        order=("${WANTED_MODULES[@]}")
    fi

    : >"$stage/etc/vcan-vm/modules"
    local f base out
    for m in "${order[@]}"; do
        if command -v modinfo >/dev/null; then
            f="$(module_file "$m")"
        else
            f="$(find "$MODDIR/kernel" -name "$m.ko*" -o -name "${m//-/_}.ko*" | head -n1)"
        fi
        if [ -z "$f" ]; then
            # built in (or not in this kernel at all): nothing to load
            continue
        fi
        base="$(basename "$f")"
        out="$stage/lib/vcan-vm-modules/${base%%.ko*}.ko"
        case "$f" in
            *.ko) cp "$f" "$out" ;;
            *.ko.xz) xz -dc "$f" >"$out" 2>/dev/null || busybox xzcat "$f" >"$out" ;;
            *.ko.zst) zstd -qdc "$f" >"$out" 2>/dev/null || busybox zstdcat "$f" >"$out" \
                || die "cannot decompress $f (install zstd)" ;;
            *.ko.gz) gzip -dc "$f" >"$out" ;;
            *) die "unknown module file type: $f" ;;
        esac
        basename "$out" >>"$stage/etc/vcan-vm/modules"
    done
    grep -q '^vcan\.ko$' "$stage/etc/vcan-vm/modules" \
        || modinfo -k "$KVER" -n vcan 2>/dev/null | grep -q builtin \
        || die "kernel $KVER has no vcan module"

    (cd "$stage" && find . -mindepth 1 | LC_ALL=C sort | busybox cpio -o -H newc -R 0:0 2>/dev/null) \
        >"$INITRD.tmp"
    mv -f "$INITRD.tmp" "$INITRD"
    printf '%s\n' "$KEY" >"$INITRD.key"
    log "built $INITRD ($(du -h "$INITRD" | cut -f1); modules: $(tr '\n' ' ' <"$stage/etc/vcan-vm/modules"))"
    rm -rf "$stage"
}

(
    flock 9
    if [ "$REBUILD" = 1 ] || [ ! -f "$INITRD" ] || [ "$(cat "$INITRD.key" 2>/dev/null)" != "$KEY" ]; then
        build_initramfs
    fi
) 9>"$CACHE_DIR/.lock"

# --- the job ----------------------------------------------------------------------------------
# Run directory (job script, status file) on the shared filesystem, outside /tmp (the VM gets a
# tmpfs /tmp). Drop leftovers of runs that were killed hard a day ago or more.
find "$CACHE_DIR" -maxdepth 1 -name 'run.*' -mmin +1440 -exec rm -rf {} + 2>/dev/null || true
RUN_DIR="$(mktemp -d "$CACHE_DIR/run.XXXXXX")"
RUN_DIR="$(cd "$RUN_DIR" && pwd -P)"
case "$RUN_DIR" in *[[:space:]]*) die "run directory path contains whitespace: $RUN_DIR" ;; esac

QEMU_PID=""   # pid of `timeout`, whose only child is qemu
cleanup() {
    if [ -n "$QEMU_PID" ] && kill -0 "$QEMU_PID" 2>/dev/null; then
        local child
        child="$(pgrep -P "$QEMU_PID" 2>/dev/null || true)"
        kill -TERM "$QEMU_PID" 2>/dev/null || true   # timeout passes TERM on to qemu
        for _ in 1 2 3 4 5 6 7 8 9 10; do
            kill -0 "$QEMU_PID" 2>/dev/null || break
            sleep 0.5
        done
        # shellcheck disable=SC2086
        kill -KILL "$QEMU_PID" $child 2>/dev/null || true
    fi
    rm -rf "$RUN_DIR"
}
trap cleanup EXIT
trap 'log "interrupted"; exit 130' INT
trap 'log "terminated"; exit 143' TERM

# PATH: also put the venv on it when one is given, active, or the command lives in one.
EXTRA_PATH=""
if [ -n "$VENV" ]; then
    VENV="$(cd "$VENV" && pwd)"
    EXTRA_PATH="$VENV/bin"
elif [[ "$1" == */* ]]; then
    # COMMAND given by path (e.g. $PWD/.venv/bin/python): if it lives in a venv, put that
    # venv's bin/ first on PATH so that tools it starts (pytest, canest) come from it too.
    cmd_dir="$(cd -- "$(dirname -- "$1")" 2>/dev/null && pwd || true)"
    if [ -n "$cmd_dir" ] && [ -f "$cmd_dir/../pyvenv.cfg" ]; then EXTRA_PATH="$cmd_dir"; fi
fi

# The VM mounts a fresh tmpfs on /tmp: files on 9p that are unlinked while open (pytest's
# capture files, tempfile.TemporaryFile) fail there with ENOENT. Entries of the host's /tmp
# that the command needs (working directory, venv, command, /tmp/... arguments, this run
# directory) are bind-mounted back into it from the host. CANEST_VM_HOST_TMP=1 keeps the whole
# host /tmp instead.
tmp_entry() {  # path -> its first component below /tmp, if it is under /tmp
    local p
    p="$(readlink -m -- "$1" 2>/dev/null)" || return 0
    case "$p" in /tmp/?*) p="${p#/tmp/}"; echo "${p%%/*}" ;; esac
}
{
    if [ "${CANEST_VM_HOST_TMP:-0}" = 1 ]; then
        echo '*'
    else
        for p in "$PWD" "$RUN_DIR" "$EXTRA_PATH" "${VIRTUAL_ENV:-}" "$SCRIPT_DIR"; do
            if [ -n "$p" ]; then tmp_entry "$p"; fi
        done
        for a in "$@"; do
            case "$a" in
                /tmp/*) tmp_entry "$a" ;;
                *=/tmp/*) tmp_entry "${a#*=}" ;;
                */*) if [ -e "$a" ]; then tmp_entry "$a"; fi ;;
            esac
        done
    fi
    true
} | sort -u >"$RUN_DIR/keep-tmp"

HOST_TTY=0
if [ -t 1 ]; then HOST_TTY=1; fi

{
    echo "#!/bin/bash"
    echo "# generated by scripts/vcan-vm.sh: the caller's environment, directory and command"
    # drop read-only variables (they cannot be re-declared) and per-shell ones
    printf '%s\n' "$CALLER_ENV" | grep -Ev '^declare -[a-zA-Z]*r[a-zA-Z]* |^declare -x (_|SHLVL|OLDPWD|PWD)='
    if [ -n "$VENV" ]; then
        printf 'export VIRTUAL_ENV=%q\n' "$VENV"
    fi
    if [ -n "$EXTRA_PATH" ]; then
        printf 'export PATH=%q"${PATH:+:$PATH}"\n' "$EXTRA_PATH"
    fi
    echo 'export CANEST_IN_VCAN_VM=1'
    # TMPDIR inside the host's /tmp: recreate it (empty) in the VM's tmpfs
    echo 'if [ -n "${TMPDIR:-}" ] && [ ! -d "$TMPDIR" ]; then mkdir -p -- "$TMPDIR"; fi'
    printf 'cd -- %q || exit 126\n' "$PWD"
    printf 'cmd=('; printf ' %q' "$@"; printf ' )\n'
    if [ "$HOST_TTY" = 1 ]; then
        echo 'exec "${cmd[@]}"'
    else
        # Host stdout is not a terminal: do not let the command see the serial tty either
        # (same buffering/colour behaviour as on the host).
        echo '"${cmd[@]}" 2>&1 | cat'
        echo 'exit "${PIPESTATUS[0]}"'
    fi
} >"$RUN_DIR/job.sh"

APPEND="console=ttyS0 quiet loglevel=3 panic=-1 random.trust_cpu=on canest_run=$RUN_DIR"
if [ -n "$NINEP_OPTS" ]; then APPEND="$APPEND canest_9p_opts=$NINEP_OPTS"; fi

QEMU=(qemu-system-x86_64
    -accel tcg -cpu max -m "$MEMORY" -smp "$SMP"
    -nographic -no-reboot -nic none -vga none
    -device virtio-rng-pci
    -kernel "$KERNEL" -initrd "$INITRD" -append "$APPEND"
    -virtfs "local,path=/,mount_tag=hostroot,security_model=passthrough,id=hostroot,multidevs=remap")

# qboot: a minimal firmware that boots -kernel directly, faster than SeaBIOS and without its
# terminal-reset escape sequences on the serial console.
for fw in /usr/share/qemu/qboot.rom /usr/share/qboot/bios.bin; do
    if [ -f "$fw" ]; then QEMU+=(-bios "$fw"); break; fi
done

log "booting kernel $KVER (timeout ${TIMEOUT}s): $*"
START=$(date +%s)
# Background + wait so that the INT/TERM traps run at once and kill the VM.
timeout --kill-after=10 "$TIMEOUT" "${QEMU[@]}" </dev/null &
QEMU_PID=$!
set +e
wait "$QEMU_PID"
QRC=$?
set -e
QEMU_PID=""
ELAPSED=$(( $(date +%s) - START ))

if [ "$QRC" -eq 124 ] || [ "$QRC" -eq 137 ]; then
    log "timed out after ${TIMEOUT}s: VM killed"
    exit 124
fi
if [ ! -s "$RUN_DIR/status" ]; then
    log "the VM stopped (qemu exit $QRC) without reporting the command's status"
    exit 125
fi
RC="$(tr -dc '0-9' <"$RUN_DIR/status")"
log "command exited with status $RC (VM ran ${ELAPSED}s)"
exit "${RC:-125}"
