"""Test-wide settings: headless MuJoCo rendering and no network for Hugging Face libraries."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before any test module imports mujoco
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
