#!/usr/bin/env bash
# Run one command inside a chroot with /proc, /dev and /dev/shm mounted and
# extra folders bind-mounted, and unmount everything afterwards.
#
#   tools/chroot_run.sh ROOT [--bind SRC] [--bind-ro SRC] [--env K=V]... -- CMD...
#
# --bind SRC mounts the host folder SRC at the same path inside the chroot, so
# paths mean the same thing on both sides (a test can pass host paths as
# arguments). The whole run lives in a private mount and PID namespace
# (unshare): the mounts are never visible to the host, and when this script
# ends or is killed, every process started inside (Xvfb, Blender) ends with it.
# The trap still unmounts innermost first, also on failure. The chroot gets
# a fresh, empty /tmp (tmpfs) each time.
set -euo pipefail

if [[ $# -lt 3 ]]; then
    echo "usage: $0 ROOT [--bind SRC] [--bind-ro SRC] [--env K=V]... -- CMD..." >&2
    exit 2
fi

if [[ -z "${SLIM_CHROOT_IN_NS:-}" ]]; then
    # Re-enter through unshare; --kill-child tears the namespace down if we die.
    SLIM_CHROOT_IN_NS=1 exec unshare --mount --pid --fork --kill-child \
        --propagation private -- "$0" "$@"
fi

root=$(readlink -f "$1"); shift
[[ -x "$root/bin/sh" ]] || { echo "chroot_run: $root is not a chroot" >&2; exit 2; }

binds=()     # "src|ro" pairs in mount order
envs=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --bind) binds+=("$(readlink -f "$2")|rw"); shift 2 ;;
        --bind-ro) binds+=("$(readlink -f "$2")|ro"); shift 2 ;;
        --env) envs+=("$2"); shift 2 ;;
        --) shift; break ;;
        *) echo "chroot_run: unknown option $1" >&2; exit 2 ;;
    esac
done
[[ $# -gt 0 ]] || { echo "chroot_run: no command given" >&2; exit 2; }

mounted=()   # mount points, outermost first
cleanup() {
    local i
    for ((i = ${#mounted[@]} - 1; i >= 0; i--)); do
        umount "${mounted[$i]}" 2>/dev/null || umount -l "${mounted[$i]}" || true
    done
}
trap cleanup EXIT
trap 'exit 130' INT TERM

mount_at() {  # mount_at TARGET ARGS...: mount, remember for cleanup
    local target=$1; shift
    mount "$@" "$target"
    mounted+=("$target")
}

mount_at "$root/proc" -t proc proc
mount_at "$root/dev" --bind /dev
mount_at "$root/dev/shm" --bind /dev/shm
# A fresh /tmp per run: Blender's and PulseAudio's temporary files vanish with it.
mount_at "$root/tmp" -t tmpfs -o mode=1777,size=4g tmpfs
for entry in "${binds[@]}"; do
    src=${entry%|*}; mode=${entry##*|}
    [[ -e "$src" ]] || { echo "chroot_run: $src does not exist" >&2; exit 2; }
    target="$root$src"
    [[ -d "$src" ]] || { echo "chroot_run: $src is not a folder" >&2; exit 2; }
    # Mount points outside /tmp (the repository, the scans) stay as empty
    # folders in the chroot: removing them would detach the same mounts of
    # runs going on in parallel (other namespaces). Those under /tmp live in
    # this run's tmpfs.
    mkdir -p "$target"
    mount_at "$target" --bind "$src"
    if [[ $mode == ro ]]; then
        mount -o remount,bind,ro "$target"
    fi
done

status=0
chroot "$root" /usr/bin/env -i PATH=/usr/local/bin:/usr/bin:/bin HOME=/root LANG=C.UTF-8 \
    "${envs[@]}" "$@" || status=$?
exit "$status"
