#!/usr/bin/env bash
# Set up everything the toolkit needs on a Debian machine: system packages, a virtual
# environment in .venv, and the project with its test extras.  Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages: Open3D needs libusb, libGL and libEGL to import, and Vulkan with Mesa's
# software driver (llvmpipe) for its headless renderer (slam inspect --report's 3D view); the
# report test opens the page in headless Chromium; Debian's python3 needs python3-venv.
need=()
for pkg in libusb-1.0-0 libgl1 libegl1 libvulkan1 mesa-vulkan-drivers libgomp1 chromium; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
python3 -c "import ensurepip, venv" 2>/dev/null || need+=(python3-venv)
if [ ${#need[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${need[*]}"
    sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq "${need[@]}"
fi

python3 - <<'PY'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"setup: Python >= 3.11 is required, found {sys.version.split()[0]}")
PY

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test,ray]'
# numba compiles its kernels at their first call (~40 s) and caches them beside their modules:
# here, once, instead of in the first run
.venv/bin/python -m slam.warmup
echo "setup: ready (.venv/bin/slam)"
