#!/usr/bin/env bash
# Build a Debian chroot with that suite's Blender (and Xvfb, ImageMagick,
# numpy) for the tests that need a real `blender` binary. Idempotent: the
# finished chroot carries a stamp and a second run returns at once.
#
#   tools/make_debian_chroot.sh SUITE [DEST]   (default DEST: .cache/SUITE)
#
# The suites the tests use: trixie (Blender 4.3, OpenGL) and sid (Blender
# 5.2 LTS, OpenGL and Vulkan through Mesa's lavapipe); see
# tools/make_trixie_chroot.sh, tools/make_sid_chroot.sh and docs/DEVELOPING.md.
#
# Needs root. The mirror is read from this machine's own apt sources, so no
# host name is written into the project. The chroot is built under
# DEST/root.partial and renamed to DEST/root when complete, so an
# interrupted build never looks finished. The stamp records the package list:
# when the list changes, the missing packages are added to the existing chroot.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
suite=${1:?usage: make_debian_chroot.sh SUITE [DEST]}
dest=${2:-.cache/$suite}
root="$dest/root"
stamp="$dest/ready.stamp"
partial="$dest/root.partial"
name="make_debian_chroot($suite)"
# libegl* make `blender -b` find EGL (background GPU); the GUI uses GLX.
packages=(blender python3-numpy xvfb xauth imagemagick libegl1 libegl-mesa0 libgl1-mesa-dri)
apt_opts=()
case "$suite" in
    trixie) ;;
    sid)
        # Blender 5.2's Vulkan backend, in software (Mesa's lavapipe).
        packages+=(mesa-vulkan-drivers libvulkan1)
        # The unstable suite's Release file is regenerated often and a
        # mirror's copy is regularly past its Valid-Until date.
        apt_opts=(-o Acquire::Check-Valid-Until=false) ;;
    *) echo "$name: unknown suite (trixie or sid)" >&2; exit 2 ;;
esac
wanted="packages: ${packages[*]}"

if [[ -f "$stamp" && -x "$root/usr/bin/blender" && "$(sed -n 1p "$stamp")" == "$wanted" ]]; then
    exit 0
fi
[[ $(id -u) -eq 0 ]] || { echo "$name: needs root (debootstrap, mount, chroot)" >&2; exit 1; }

host_mirror() {
    local uri=""
    if [[ -f /etc/apt/sources.list.d/debian.sources ]]; then
        uri=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources)
    fi
    if [[ -z "$uri" && -f /etc/apt/sources.list ]]; then
        uri=$(awk '$1 == "deb" && $0 !~ /security/ {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}' /etc/apt/sources.list)
    fi
    [[ -n "$uri" ]] || { echo "$name: no Debian mirror found in /etc/apt sources" >&2; return 1; }
    echo "$uri"
}

remove_tree() {  # never follow a bind mount out of the tree
    if [[ -e "$1" ]]; then
        if findmnt -rn -o TARGET | grep -q "^$(readlink -f "$1")"; then
            echo "$name: something is mounted under $1; unmount it first" >&2
            return 1
        fi
        rm -rf --one-file-system "$1"
    fi
}

install_packages() {  # install_packages ROOT
    "$here/chroot_run.sh" "$1" -- apt-get "${apt_opts[@]}" update -q
    "$here/chroot_run.sh" "$1" --env DEBIAN_FRONTEND=noninteractive -- \
        apt-get "${apt_opts[@]}" install -y -q --no-install-recommends "${packages[@]}"
    "$here/chroot_run.sh" "$1" -- apt-get clean
}

write_stamp() {
    { echo "$wanted"; "$here/chroot_run.sh" "$root" -- blender --version 2>/dev/null | sed -n 1p; } > "$stamp.tmp"
    mv "$stamp.tmp" "$stamp"
}

start=$SECONDS
if [[ -f "$stamp" && -x "$root/usr/bin/blender" ]]; then
    echo "== package list changed: adding to the existing $suite chroot"
    install_packages "$root"
    write_stamp
    exit 0
fi

if ! command -v debootstrap >/dev/null; then
    "$here/install_system_deps.sh" debootstrap
fi

mkdir -p "$dest"
remove_tree "$partial"
rm -f "$stamp"
mirror=$(host_mirror)

echo "== [$((SECONDS - start)) s] debootstrap $suite (minbase)"
debootstrap --variant=minbase "$suite" "$partial" "$mirror"

# A throw-away test system: no fsync per file, no manuals or docs (faster unpacking).
cat > "$partial/etc/dpkg/dpkg.cfg.d/slim-test-chroot" <<'CFG'
force-unsafe-io
path-exclude=/usr/share/doc/*
path-exclude=/usr/share/man/*
path-exclude=/usr/share/info/*
CFG

echo "== [$((SECONDS - start)) s] apt-get install ${packages[*]}"
install_packages "$partial"

echo "== [$((SECONDS - start)) s] disable the splash screen (saved in the chroot's /root preferences)"
"$here/chroot_run.sh" "$partial" -- blender -b --factory-startup --python-exit-code 1 --python-expr \
    "import bpy; bpy.context.preferences.view.show_splash = False; bpy.ops.wm.save_userpref()"
[[ -n "$(find "$partial/root/.config/blender" -name userpref.blend)" ]] || {
    echo "$name: the splash-free preferences were not saved" >&2; exit 1; }

remove_tree "$root"
mv "$partial" "$root"
write_stamp
echo "== $suite chroot ready in $((SECONDS - start)) s: $(sed -n 2p "$stamp")"
