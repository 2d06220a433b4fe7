#!/usr/bin/env bash
# The socketcan test tier, run for real.
#
# Where the host can create vcan0 itself, the tier runs here directly. Otherwise
# it boots Debian's kernel in a small QEMU VM (virtme-ng, software emulation:
# --disable-kvm) that shares this file system, brings up vcan0 inside and runs
# the tier there against the checkout in the current directory. The exit status
# is the tier's (124 if the time limit is hit); the elapsed seconds are printed.
#
# Usage: .ci/vm-tier.sh [extra pytest args...]      (from the checkout's root)
# Environment:
#   VENV            virtualenv with the project's dependencies (default .venv)
#   TIER_TIMEOUT    time limit of the whole tier in seconds (default 1200)
#   VM_MEMORY       guest memory (default 1G); VM_CPUS guest CPUs (default 2)
#   VM_APPEND       guest kernel command line (default "tsc=reliable")
#   VM_QEMU_OPTS    extra QEMU options (vng --qemu-opts), e.g. "-cpu max,avx=off"
#   VIRTME_NG_SPEC  pip requirement for virtme-ng (default virtme-ng==1.42)
#   VM_BLOCK_MODULES  top-level modules made unimportable inside the VM (default asammdf;
#                   empty: none). python-can's can.io.mf4 imports asammdf (and with it
#                   pandas and pyarrow) on every `import can`: ~30 s under emulation, and
#                   the socketcan tier reads no MF4.
set -euo pipefail

# The test tier itself: change it here. Run from the checkout with the venv's bin first on PATH.
# Only the test modules that mark tests `socketcan` are collected: collecting all of tests/ and
# hil_tests/ costs 30-60 s under emulation. -rsxP: skips, xfails and the output of passed tests
# (the measured jitter, timing and verdict numbers) go to the log.
TIER_FILES="$(grep -l -E 'mark\.socketcan' tests/test_*.py hil_tests/test_*.py 2>/dev/null | tr '\n' ' ' || true)"
TIER_CMD="${TIER_CMD:-python -m pytest -m socketcan -rsxP -p no:cacheprovider ${TIER_FILES:-tests hil_tests}}"

CHECKOUT="$PWD"
VENV="$(cd "${VENV:-.venv}" && pwd)"
TIER_TIMEOUT="${TIER_TIMEOUT:-1200}"
VM_MEMORY="${VM_MEMORY:-1G}"
VM_CPUS="${VM_CPUS:-2}"
VM_APPEND="${VM_APPEND:-tsc=reliable}"
VM_QEMU_OPTS="${VM_QEMU_OPTS:-}"
VIRTME_NG_SPEC="${VIRTME_NG_SPEC:-virtme-ng==1.42}"
VM_BLOCK_MODULES="${VM_BLOCK_MODULES-asammdf}"
DEB_PACKAGES=(qemu-system-x86 linux-image-amd64 can-utils busybox-static)

# Tell the tests that skipping for want of vcan0 is a failure here, not a pass.
export CANHIL_REQUIRE_SOCKETCAN=1

log() { printf 'vm-tier: %s\n' "$*" >&2; }
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

start=$(date +%s)
log "host load average at start $(cut -d' ' -f1-3 /proc/loadavg), $(nproc) CPUs"
INNER_SCRIPT=""
SITE_DIR=""
finish() {
    local rc=$?
    if [ -n "$INNER_SCRIPT" ]; then rm -f "$INNER_SCRIPT"; fi
    if [ -n "$SITE_DIR" ]; then rm -rf "$SITE_DIR"; fi
    log "socketcan tier ($1) took $(( $(date +%s) - start )) s, exit status $rc" \
        "(host load average $(cut -d' ' -f1-3 /proc/loadavg))"
    exit "$rc"
}

# (a) The host has SocketCAN: run the tier right here.
if $SUDO "$VENV/bin/python" -c "from tools.vcan import vcan_up; vcan_up('vcan0')" 2>/dev/null; then
    log "host has SocketCAN (vcan0 is up): running the tier directly"
    trap 'finish host' EXIT
    PATH="$VENV/bin:$PATH" timeout --kill-after=30 "$TIER_TIMEOUT" bash -c "$TIER_CMD \"\$@\"" tier "$@"
    exit $?
fi

# (b) No SocketCAN here: boot a VM.
log "host has no SocketCAN: running the tier in a virtme-ng VM (software emulation)"
missing=()
for pkg in "${DEB_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing ${missing[*]}"
    if ! compgen -G "/var/lib/apt/lists/*_Packages" >/dev/null; then
        $SUDO apt-get update -qq
    fi
    if ! $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null; then
        log "install failed; refreshing package lists and retrying"
        $SUDO apt-get update -qq
        $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    fi
fi
if [ ! -x "$VENV/bin/vng" ]; then
    log "installing $VIRTME_NG_SPEC into $VENV"
    "$VENV/bin/python" -m pip install -q "$VIRTME_NG_SPEC"
fi

# The newest installed Debian kernel that has its modules (the host's own may be absent).
KERNEL=""
for image in $(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V -r); do
    if [ -d "/lib/modules/${image#/boot/vmlinuz-}/kernel" ]; then KERNEL="$image"; break; fi
done
if [ -z "$KERNEL" ]; then log "no kernel image with modules in /boot"; exit 1; fi

# Python under software emulation is 20-40x slower than here, and every file
# access over the VM's 9p share (no caching) is a round trip: exporting the venv
# and its base Python as separate read-only shares and remounting them inside
# with cache=loose makes a warm `import can` 3-4x faster.
BASE_PREFIX="$("$VENV/bin/python" -c 'import sys; print(sys.base_prefix)')"
FAST_DIRS=("$(realpath "$VENV")")
case "$(realpath "$BASE_PREFIX")" in
    /usr|/usr/*) ;;  # the system Python stays on the root share
    *) FAST_DIRS+=("$(realpath "$BASE_PREFIX")") ;;
esac
RODIRS=()
for dir in "${FAST_DIRS[@]}"; do RODIRS+=(--rodir "$dir=$dir"); done

# A sitecustomize.py on the guest's PYTHONPATH that makes VM_BLOCK_MODULES unimportable
# (a None entry in sys.modules: `import asammdf` raises ImportError, and python-can
# quietly goes without MF4 support). It lives in a temp dir on the host's /tmp, which
# the guest sees through its /tmp overlay; every Python the tier starts, subprocesses
# included, inherits PYTHONPATH.
SITE_DIR="$(mktemp -d "${TMPDIR:-/tmp}/vm-tier-site.XXXXXX")"
chmod 755 "$SITE_DIR"
# matplotlib's font cache, built here in seconds (the guest's HOME is new at every boot, and
# building it under emulation takes about half a minute); the guest's MPLCONFIGDIR points here.
MPLCONFIGDIR="$SITE_DIR/matplotlib" "$VENV/bin/python" -c "import matplotlib.font_manager" \
    || log "could not build matplotlib's font cache (the guest will)"
cat > "$SITE_DIR/sitecustomize.py" <<EOF_SITE
# Written by .ci/vm-tier.sh for the VM's socketcan tier: these modules cannot be imported here.
import sys

sys.modules.update(dict.fromkeys("$VM_BLOCK_MODULES".split()))
EOF_SITE

# A fixed pure-Python loop timed here and in the guest: how much slower the guest runs now
# (20-30x on an idle 2-CPU host; a busy host, e.g. another VM, makes it much slower, and the
# tier's real-time tests with it).
CALIBRATION='import time; t = time.perf_counter(); sum(i * i for i in range(200000)); print(round((time.perf_counter() - t) * 1e3, 1))'
HOST_CALIBRATION_MS="$("$VENV/bin/python" -c "$CALIBRATION")"

# The guest's script goes in a file: vng passes --exec on the kernel command line
# (base64), and a script longer than about 1.5 kB silently hangs the guest's boot.
# Inside the guest only PATH, HOME, PWD and TERM come from virtme: set the rest here.
# HOME (/root) is read-only there; /tmp is a throw-away overlay over the host's /tmp;
# the checkout is shared read-write (so reports written there come back).
INNER_SCRIPT="$(mktemp "${TMPDIR:-/tmp}/vm-tier.XXXXXX.sh")"
cat > "$INNER_SCRIPT" <<EOF_INNER
set -e
for dir in ${FAST_DIRS[*]}; do
    tag=\$(awk -v d="\$dir" '\$2 == d && \$3 == "9p" {print \$1}' /proc/mounts | tail -n 1)
    if [ -n "\$tag" ] && umount "\$dir"; then
        mount -t 9p -o ro,trans=virtio,version=9p2000.L,access=any,msize=524288,cache=loose "\$tag" "\$dir"
    fi
done
export PATH='$VENV/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin'
export VIRTUAL_ENV='$VENV' CANHIL_REQUIRE_SOCKETCAN=1 PYTHONUNBUFFERED=1 LANG=C.UTF-8
export PYTHONPATH='$SITE_DIR'
export HOME=/tmp/home MPLBACKEND=Agg MPLCONFIGDIR='$SITE_DIR/matplotlib'
mkdir -p "\$HOME"
cd '$CHECKOUT'
modprobe vcan
modprobe can-isotp || echo "vm-tier: no can-isotp module (the diagnostics tests will say so)" >&2
ip link add dev vcan0 type vcan
ip link set dev vcan0 mtu 16
ip link set dev vcan0 up
echo "vm-tier: guest up after \$(cut -d' ' -f1 /proc/uptime) s (\$(uname -r), \$(nproc) CPUs," \
    "clocksource \$(cat /sys/devices/system/clocksource/clocksource0/current_clocksource))" >&2
echo "vm-tier: Python calibration loop \$(python -c '$CALIBRATION') ms in the guest," \
    "$HOST_CALIBRATION_MS ms on the host" >&2
$TIER_CMD ${*:+$(printf '%q ' "$@")}
EOF_INNER

trap 'finish VM' EXIT
# qemu opens /proc/self/fd/1 and /proc/self/fd/2 with O_TRUNC: a stdout or stderr
# redirected to a file would be truncated and overwritten. Hence the pipe through cat.
set +e
PATH="$VENV/bin:$PATH" timeout --kill-after=30 "$TIER_TIMEOUT" \
    vng --disable-kvm --run "$KERNEL" --memory "$VM_MEMORY" --cpus "$VM_CPUS" \
        --append "$VM_APPEND" --rwdir "$CHECKOUT" "${RODIRS[@]}" --cwd "$CHECKOUT" \
        ${VM_QEMU_OPTS:+"--qemu-opts=$VM_QEMU_OPTS"} --exec "bash $INNER_SCRIPT" 2>&1 </dev/null | cat
rc=${PIPESTATUS[0]}
set -e
if [ "$rc" -eq 124 ]; then log "time limit of $TIER_TIMEOUT s hit"; fi
exit "$rc"
