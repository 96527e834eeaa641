#!/usr/bin/env bash
# The Debian trixie chroot with its Blender 4.3 (see tools/make_debian_chroot.sh).
#
#   tools/make_trixie_chroot.sh [DEST]      (default .cache/trixie)
exec "$(dirname "$0")/make_debian_chroot.sh" trixie "${1:-.cache/trixie}"
