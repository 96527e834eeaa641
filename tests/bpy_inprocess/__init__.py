"""The in-process bpy lane (see conftest.py); a package so that its conftest
and helpers do not shadow tests/conftest.py."""
