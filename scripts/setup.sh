#!/usr/bin/env bash
# Idempotent set-up used by the README's commands and by .ci/run.
#  - creates the virtual environment at .venv (repository root),
#  - installs torch 2.13.0 first (a CPU wheel lies on disk; an unpinned torch would pull a CUDA build),
#  - installs densephys in editable mode with its test extra,
#  - makes sure SAPIEN finds a Vulkan device; on Debian 12 without one, installs Mesa's lavapipe
#    from Debian's bookworm-backports suite (added to the machine's existing Debian apt source).
# On a machine with an NVIDIA GPU the system driver is left alone.
# Fast (a few seconds) when everything is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="$ROOT/.venv"
PY="$VENV/bin/python"
STAMP="$VENV/.densephys-installed"

log() { echo "[setup] $*" >&2; }

if [ ! -x "$PY" ]; then
  log "creating $VENV"
  PYBIN=${PYTHON:-python3.11}
  command -v "$PYBIN" >/dev/null || PYBIN=python3
  "$PYBIN" -m venv "$VENV"
fi

hash_inputs() { cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1; }
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$(hash_inputs)" ]; then
  log "installing python packages (torch 2.13.0 first)"
  PIPLOG=$(mktemp)
  pipq() { "$PY" -m pip install -q "$@" >>"$PIPLOG" 2>&1 || { cat "$PIPLOG" >&2; exit 1; }; }
  pipq --upgrade pip setuptools wheel
  pipq torch==2.13.0
  pipq -e ".[test]"
  rm -f "$PIPLOG"
  hash_inputs > "$STAMP"
fi

# --- Vulkan for SAPIEN -------------------------------------------------------------------
render_ok() { "$PY" -c "import sapien; sapien.Scene()" >/dev/null 2>&1; }
if ! render_ok; then
  if command -v nvidia-smi >/dev/null 2>&1; then
    log "SAPIEN cannot find a Vulkan device on this NVIDIA machine; not touching the driver."
    log "Install the NVIDIA Vulkan ICD (libnvidia-gl) for your driver version."
    exit 1
  fi
  . /etc/os-release
  if [ "${ID:-}" = debian ] && [ "${VERSION_CODENAME:-}" = bookworm ]; then
    log "installing Mesa lavapipe from bookworm-backports (Debian 12's Mesa is too old for SAPIEN)"
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
    SRC=/etc/apt/sources.list.d/debian.sources
    if [ -f "$SRC" ]; then
      if ! grep -q "bookworm-backports" "$SRC"; then
        # add the backports suite to the existing Debian entry (the one listing 'bookworm-updates')
        $SUDO sed -i -E '/^Suites:.*bookworm-updates/ s/$/ bookworm-backports/' "$SRC"
      fi
    else
      # classic one-line format: reuse the mirror of the existing Debian line
      LINE=$(grep -hE '^deb .* bookworm( |$)' /etc/apt/sources.list | head -n1)
      MIRROR=$(echo "$LINE" | awk '{print $2}')
      echo "deb $MIRROR bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/backports.list >/dev/null
    fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
  else
    log "no Vulkan device for SAPIEN; install Mesa >= 25 (lavapipe) or a GPU Vulkan driver"
  fi
  render_ok || { log "SAPIEN still cannot create a render-capable scene"; exit 1; }
fi
log "ok: $("$PY" -c 'import torch, torchrl, mani_skill, sapien; print(f"torch {torch.__version__}, torchrl {torchrl.__version__}, mani_skill {mani_skill.__version__}, sapien {sapien.__version__}")' 2>/dev/null)"
