#!/usr/bin/env bash
# One idempotent set-up for a fresh Debian 12 machine: system packages (Vulkan loader, Mesa >= 24.3
# lavapipe from bookworm-backports, Chromium for browser tests), a .venv, the editable install.
# Safe to re-run: every step checks before it acts. Usage: scripts/setup.sh [--extras dev,hf]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
EXTRAS="dev,hf,ray,yolo"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --extras) EXTRAS="$2"; shift 2 ;;
    *) echo "setup: unknown argument $1" >&2; exit 2 ;;
  esac
done

step() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }
fail() { printf '\033[31m[setup] FAILED:\033[0m %s\n  fix: %s\n' "$1" "$2" >&2; exit 1; }

SUDO=""
if [[ $(id -u) -ne 0 ]]; then
  command -v sudo >/dev/null || fail "not root and no sudo" "run as root or install sudo"
  SUDO="sudo"
fi

# --- system packages -------------------------------------------------------------------------------
mesa_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [[ -n "$v" ]] && dpkg --compare-versions "$v" ge 24.3
}

need_apt=0
mesa_ok || need_apt=1
for p in libvulkan1 chromium; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || need_apt=1; done

if [[ $need_apt -eq 1 ]]; then
  command -v apt-get >/dev/null || fail "apt-get not found" "install libvulkan1, Mesa >= 24.3 lavapipe and chromium by hand"
  SRC=/etc/apt/sources.list.d/debian.sources
  BACKPORTS=/etc/apt/sources.list.d/obeyed-backports.sources
  if [[ ! -f "$BACKPORTS" ]]; then
    # The archive address is read from the machine's own apt sources, never written in this repository.
    [[ -f "$SRC" ]] || fail "no $SRC to read the Debian archive from" "add a bookworm-backports source to apt by hand"
    URI=$(awk '/^URIs:/{print $2; exit}' "$SRC")
    KEY=$(awk '/^Signed-By:/{print $2; exit}' "$SRC")
    [[ -n "$URI" ]] || fail "no URIs: line in $SRC" "add a bookworm-backports source to apt by hand"
    step "adding bookworm-backports from the machine's archive ($SRC)"
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
      "$URI" "${KEY:-/usr/share/keyrings/debian-archive-keyring.gpg}" | $SUDO tee "$BACKPORTS" >/dev/null
  fi
  step "apt-get update"
  $SUDO apt-get update -qq || fail "apt-get update" "check the machine's apt sources and network"
  step "installing Vulkan loader + Mesa lavapipe (bookworm-backports) + chromium"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null || fail "installing mesa-vulkan-drivers from bookworm-backports" \
    "run: apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium fonts-dejavu-core ffmpeg >/dev/null \
    || fail "installing chromium" "run: apt-get install chromium"
  mesa_ok || fail "Mesa lavapipe is older than 24.3 after install" "apt-get install -t bookworm-backports mesa-vulkan-drivers"
else
  step "system packages present (Mesa $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers), chromium)"
fi

# --- python environment -----------------------------------------------------------------------------
PY=${PYTHON:-python3}
command -v "$PY" >/dev/null || fail "$PY not found" "install Python >= 3.11"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || fail "Python >= 3.11 required" "install python3.11"
VENV="$ROOT/.venv"
if [[ ! -x "$VENV/bin/python" ]]; then
  step "creating $VENV"
  "$PY" -m venv "$VENV" || fail "python -m venv" "apt-get install python3-venv"
fi
STAMP="$VENV/.obeyed-installed"
HASH=$(cat "$ROOT/pyproject.toml" <(echo "$EXTRAS") | sha256sum | cut -d' ' -f1)
if [[ ! -f "$STAMP" || "$(cat "$STAMP")" != "$HASH" ]]; then
  step "installing obeyed-studio[$EXTRAS] (editable) into .venv"
  # The installed .venv takes about 8 GiB (torch and its libraries); pip fails half-way, with a bare
  # "No space left on device", on a disk with less. Say so before starting.
  FREE_GIB=$(df -Pk "$VENV" | awk 'NR==2 {print int($4 / 1048576)}')
  [[ $FREE_GIB -ge 8 ]] || fail "only $FREE_GIB GiB free on the disk of $VENV; the install needs about 8 GiB" \
    "free disk space there (old clones' .venv folders are the usual culprit), then re-run"
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null || fail "upgrading pip" "check PyPI access"
  # torch + torchvision first, exactly pinned as a pair (the `torch` extra): both lie on this machine's disk,
  # and a loose pin, or torchvision resolved against another torch, gives a stack that fails at import.
  TORCH=$(grep -oE '"torch==[^"]+"' "$ROOT/pyproject.toml" | head -1 | tr -d '"')
  TV=$(grep -oE '"torchvision==[^"]+"' "$ROOT/pyproject.toml" | head -1 | tr -d '"')
  "$VENV/bin/python" -m pip install -q "$TORCH" "$TV" || fail "installing $TORCH $TV" "pip install $TORCH $TV"
  "$VENV/bin/python" -m pip install -q -e "$ROOT[$EXTRAS]" || fail "pip install -e .[$EXTRAS]" \
    "read pip's error above; pins live in pyproject.toml"
  if [[ ",$EXTRAS," == *",dev,"* ]]; then
    # openpi-client 0.1.2 pins numpy < 2; without its deps it works beside numpy 2 (docs/platform-notes.md,
    # openpi wire protocol) and lets the tests check our wire format against it; its deps are ours already.
    "$VENV/bin/python" -m pip install -q --no-deps openpi-client==0.1.2 || fail "installing openpi-client" \
      "pip install --no-deps openpi-client==0.1.2"
  fi
  echo "$HASH" > "$STAMP"
else
  step ".venv up to date"
fi
step "done: activate with 'source .venv/bin/activate' or run .venv/bin/obeyed"
