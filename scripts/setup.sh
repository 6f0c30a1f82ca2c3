#!/usr/bin/env bash
# Set up a fresh machine: Python 3.12 in .venv at the repository root, both distributions of the
# repository (editable): lerobot_env_calvin and lerobot_policy_mdt with its test extra, and FFmpeg's
# shared libraries for torchcodec. Safe to re-run; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python312() {
  if command -v pyenv >/dev/null 2>&1; then
    local version
    version=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -V | tail -n 1 || true)
    if [ -n "$version" ]; then
      echo "$(pyenv root)/versions/$version/bin/python3.12"
      return
    fi
  fi
  for candidate in python3.12 python3; do
    if command -v "$candidate" >/dev/null 2>&1 &&
      "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))'; then
      command -v "$candidate"
      return
    fi
  done
  echo "error: LeRobot 0.7 needs Python 3.12; install it (e.g. 'pyenv install 3.12') and re-run" >&2
  exit 1
}

if [ ! -x .venv/bin/python ]; then
  python=$(find_python312)
  echo "creating .venv with $python"
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip

# PyPI has no cp312 wheel of pybullet, and the wheel pip builds in an isolated environment lacks
# NumPy support, which makes every camera image a slow Python list. Build it once against NumPy,
# keep the wheel, and let the project's install take it from there (CI then builds nothing).
wheels="${XDG_CACHE_HOME:-$HOME/.cache}/lerobot-mdt/wheels"
build_pybullet() {
  .venv/bin/python -m pip install --quiet numpy setuptools wheel
  echo "building pybullet $1 with NumPy support (once, several minutes)"
  .venv/bin/python -m pip wheel --quiet --no-deps --no-build-isolation --no-binary pybullet \
    --no-cache-dir -w "$wheels" "pybullet$1"
}
mkdir -p "$wheels"
if ! ls "$wheels"/pybullet-*.whl >/dev/null 2>&1; then
  build_pybullet ">=3.2.6"
fi
# setuptools' note that an editable install can be shadowed by same-named folders says nothing a
# user of this repository can act on: keep it out of the first command's output.
PYTHONWARNINGS="ignore:Editable installation" \
  .venv/bin/python -m pip install --quiet --find-links "$wheels" -e distributions/lerobot_env_calvin -e '.[test]'
# A newer pybullet than the kept wheel may have come from PyPI, built without NumPy: build that one.
if ! .venv/bin/python -c 'import sys, pybullet; sys.exit(not pybullet.isNumpyEnabled())' 2>/dev/null; then
  version=$(.venv/bin/python -c 'import importlib.metadata as m; print(m.version("pybullet"))')
  ls "$wheels"/pybullet-"$version"-*.whl >/dev/null 2>&1 || build_pybullet "==$version"
  .venv/bin/python -m pip install --quiet --force-reinstall --no-deps "$wheels"/pybullet-"$version"-*.whl
fi

if ! ldconfig -p 2>/dev/null | grep -q 'libavcodec\.so'; then
  echo "installing FFmpeg's shared libraries (torchcodec decodes videos with them)"
  sudo_cmd=""
  [ "$(id -u)" -eq 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  $sudo_cmd apt-get install -y -qq ffmpeg
fi
echo "set-up done: $(.venv/bin/python -c 'import lerobot, torch; print("lerobot", lerobot.__version__, "torch", torch.__version__)')"
