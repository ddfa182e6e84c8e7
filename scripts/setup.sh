#!/usr/bin/env bash
# Set up primitive_wbc from nothing: a venv in the checkout with every dependency pinned,
# the interface package built and installed into it, the project installed editable.
# Idempotent: each step is skipped when its inputs have not changed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=${VENV:-$ROOT/.venv}
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
STAMP=$VENV/.primitive_wbc

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$PY" -m venv "$VENV"
fi
mkdir -p "$STAMP"
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

# `. .venv/bin/activate` also puts the venv on AMENT_PREFIX_PATH (a stock `ros2 run` finds
# the package there); checked on every run, cheap and idempotent, so an existing venv gets it.
"$VENV/bin/python" scripts/activate_ament.py "$VENV/bin/activate"

req_hash=$(hash_of requirements.txt constraints.txt requirements-nodeps.txt)
if [ "$(cat "$STAMP/requirements" 2>/dev/null)" != "$req_hash" ]; then
  echo "[setup] installing pinned dependencies"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r requirements.txt -c constraints.txt
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps -r requirements-nodeps.txt
  echo "$req_hash" > "$STAMP/requirements"
fi

ifc_hash=$(hash_of primitive_wbc_interfaces/CMakeLists.txt primitive_wbc_interfaces/package.xml \
  primitive_wbc_interfaces/msg/*.msg primitive_wbc_interfaces/srv/*.srv)
if [ "$(cat "$STAMP/interfaces" 2>/dev/null)" != "$ifc_hash" ]; then
  echo "[setup] building primitive_wbc_interfaces"
  BUILD=$ROOT/build/primitive_wbc_interfaces
  rm -rf "$BUILD"
  mkdir -p "$BUILD"
  (
    export VIRTUAL_ENV=$VENV PATH=$VENV/bin:$PATH AMENT_PREFIX_PATH=$VENV
    cmake -S primitive_wbc_interfaces -B "$BUILD" -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF >"$BUILD/configure.log" 2>&1 \
      || { cat "$BUILD/configure.log"; exit 1; }
    cmake --build "$BUILD" -j2 >"$BUILD/build.log" 2>&1 || { tail -50 "$BUILD/build.log"; exit 1; }
    cmake --install "$BUILD" >"$BUILD/install.log" 2>&1 || { tail -50 "$BUILD/install.log"; exit 1; }
  )
  # rosidl installs the Python package under lib/python3.11/site-packages of the prefix,
  # which is the venv's own site-packages.
  "$VENV/bin/python" -c "import primitive_wbc_interfaces.srv" \
    || { echo "[setup] primitive_wbc_interfaces does not import"; exit 1; }
  echo "$ifc_hash" > "$STAMP/interfaces"
fi

pkg_hash=$(hash_of setup.py setup.cfg package.xml scripts/setup.sh)
if [ "$(cat "$STAMP/package" 2>/dev/null)" != "$pkg_hash" ]; then
  echo "[setup] installing primitive_wbc (editable)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  # Make the venv an ament prefix for this package too: `ros2 run primitive_wbc <exe>` looks
  # in lib/primitive_wbc/ (where setup.cfg puts the scripts, as colcon does), and the venv's
  # bin/ must have them on PATH. Whichever of the two pip filled, link the other to it.
  mkdir -p "$VENV/share/ament_index/resource_index/packages" "$VENV/share/primitive_wbc" \
    "$VENV/lib/primitive_wbc"
  touch "$VENV/share/ament_index/resource_index/packages/primitive_wbc"
  cp package.xml "$VENV/share/primitive_wbc/package.xml"
  exes=$("$VENV/bin/python" - <<'PY'
import re
text = open("setup.py").read()
print(" ".join(re.findall(r'"(\w+) = [\w.]+:main"', text)))
PY
)
  for exe in $exes; do
    lib="$VENV/lib/primitive_wbc/$exe" bin="$VENV/bin/$exe"
    if [ -f "$lib" ] && [ ! -L "$lib" ]; then
      ln -sf "$lib" "$bin"
    elif [ -f "$bin" ] && [ ! -L "$bin" ]; then
      ln -sf "$bin" "$lib"
    else
      echo "[setup] console script $exe was not installed"; exit 1
    fi
  done
  echo "$pkg_hash" > "$STAMP/package"
fi
echo "[setup] ready: $VENV"
