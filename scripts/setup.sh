#!/usr/bin/env bash
# Set up a fresh machine: system libraries for headless MuJoCo rendering (only if missing),
# a Python 3.11 virtual environment in .venv, and this project with its dev and onnx extras.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if ! ldconfig -p 2>/dev/null | grep -q "libEGL.so.1"; then
  echo "[setup] installing Mesa EGL for headless rendering (apt-get)"
  if command -v apt-get >/dev/null; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libgl1 libgl1-mesa-dri >/dev/null
  else
    echo "[setup] no apt-get: install an EGL implementation (Mesa) yourself" >&2
  fi
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
echo "[setup] installing the project into .venv (the first time takes a few minutes: torch is large)"
.venv/bin/python -m pip install -q -e ".[dev,onnx]" 2>&1 | grep -vE "is ignored: it is neither|does not provide the extra" || true
.venv/bin/python -c "import reranker, envs, policies, lerobot_policy_reranker" && echo "[setup] done"
