#!/usr/bin/env bash
# The Debian sid (unstable) chroot with its Blender 5.2 LTS and Mesa's
# Vulkan drivers (see tools/make_debian_chroot.sh).
#
#   tools/make_sid_chroot.sh [DEST]         (default .cache/sid)
exec "$(dirname "$0")/make_debian_chroot.sh" sid "${1:-.cache/sid}"
