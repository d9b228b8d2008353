#!/usr/bin/env bash
# Create .venv and install the project with the requested extras.
# Usage: scripts/bootstrap.sh [extras]   e.g. "dev" or "dev,ros"
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-dev}"
py="${PY:-python3}"

if ! "$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)'; then
  echo "bootstrap: $py is $("$py" --version 2>&1); AnyGoal Edge needs Python >= 3.10" >&2
  exit 1
fi

# System packages some extras need; installed only when running as root with apt-get.
apt_pkgs=()
case ",$extras," in *,realsense,*) apt_pkgs+=(libusb-1.0-0) ;; esac
case ",$extras," in *,sim,*) apt_pkgs+=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2) ;; esac
# The tests verify the shipped systemd unit with systemd-analyze (the package, not a running systemd).
case ",$extras," in *,dev,*) command -v systemd-analyze >/dev/null || apt_pkgs+=(systemd) ;; esac
if [ ${#apt_pkgs[@]} -gt 0 ]; then
  missing=()
  for p in "${apt_pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
    else
      echo "bootstrap: please install system packages: ${missing[*]}" >&2
    fi
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q -e ".[${extras}]"
echo "bootstrap: .venv ready with extras [${extras}]"
