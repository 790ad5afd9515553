#!/usr/bin/env bash
# Headless MuJoCo rendering needs Mesa's EGL (docs/reference.md section 8). Install the Debian packages
# when they are missing and we are root; otherwise print the exact command. Fast when present.
set -euo pipefail
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0)
missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
  echo "warning: headless rendering needs Mesa EGL (${missing[*]}); install it with your package manager." >&2
  exit 0
fi
if [ "$(id -u)" -eq 0 ]; then
  echo "installing Mesa for headless rendering: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "warning: headless MuJoCo rendering needs Mesa. Run:" >&2
  echo "    sudo apt-get install -y --no-install-recommends ${missing[*]}" >&2
fi
