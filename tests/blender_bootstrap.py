"""Runs inside Blender (bpy module or the real binary) before a test script.

Started by tests/blender_runner.py as
    VENV/bin/python blender_bootstrap.py -- SCRIPT ARGS...
    blender -b ... --python blender_bootstrap.py -- SCRIPT ARGS...
It puts the repository (so `import slim_addon` works), tests/ (so
`import blender_side` works) and tests/blender_scripts/ on sys.path, then runs SCRIPT as __main__ with
sys.argv = [SCRIPT, *ARGS].
"""

import os
import runpy
import sys

sys.dont_write_bytecode = True  # the chroot's Python must not litter the repo

repo = os.environ["SLIM_REPO"]
argv = sys.argv[sys.argv.index("--") + 1:]
if not argv:
    raise SystemExit("blender_bootstrap: no script given after --")
script = os.path.abspath(argv[0])

# The one sys.path edit of the test harness: Blender binaries ignore PYTHONPATH
# and know nothing of the venv's editable install.
sys.path[:0] = [repo, os.path.join(repo, "tests"), os.path.join(repo, "tests", "blender_scripts")]
sys.argv = [script, *argv[1:]]
runpy.run_path(script, run_name="__main__")
