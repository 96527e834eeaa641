"""Blender extension entry point: everything lives in the slim_addon package."""

from .slim_addon import register, unregister  # noqa: F401
