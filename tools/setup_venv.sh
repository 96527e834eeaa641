#!/usr/bin/env bash
# Create (or reuse) a Python 3.11 virtual environment and install a
# requirements file into it. bpy wheels exist for CPython 3.11 only.
#
#   tools/setup_venv.sh VENV REQUIREMENTS
#
# The interpreter is $PYTHON if set, else python3.11, else python3 when it is
# 3.11; on Debian without ensurepip, python3-venv is installed first.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
venv=$1
requirements=$2

is_py311() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; }

find_python() {
    local candidate
    for candidate in ${PYTHON:-} python3.11 python3 /usr/bin/python3.11; do
        if command -v "$candidate" >/dev/null && is_py311 "$candidate"; then
            echo "$candidate"
            return 0
        fi
    done
    return 1
}

if [[ -x "$venv/bin/python" ]] && is_py311 "$venv/bin/python" && "$venv/bin/python" -m pip --version >/dev/null 2>&1; then
    echo "== reusing $venv ($("$venv/bin/python" --version))"
else
    if ! python=$(find_python); then
        # Debian 12 ships Python 3.11 as python3.
        "$here/install_system_deps.sh" python3 python3-venv
        python=$(find_python) || { echo "setup_venv: Python 3.11 not found (bpy needs exactly 3.11)" >&2; exit 1; }
    fi
    if ! "$python" -c 'import ensurepip, venv' 2>/dev/null; then
        "$here/install_system_deps.sh" python3-venv
    fi
    echo "== creating $venv with $python ($("$python" --version))"
    rm -rf "$venv"
    "$python" -m venv "$venv"
fi

echo "== pip install -r $requirements into $venv"
"$venv/bin/python" -m pip install --disable-pip-version-check -q -r "$requirements"
