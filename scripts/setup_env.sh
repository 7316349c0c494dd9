#!/usr/bin/env bash
# Create .venv/ at the repository root and install everything; idempotent (a second run is fast).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.orstereo-setup-done"
reqs="$root/scripts/requirements.txt"
if [ -f "$stamp" ] && [ "$stamp" -nt "$reqs" ]; then
  exit 0
fi
[ -x "$venv/bin/python" ] || python3.11 -m venv "$venv" 2>/dev/null || python3 -m venv "$venv"
pip() { "$venv/bin/python" -m pip --disable-pip-version-check -q "$@"; }
# torch first: this exact version is a CPU build on this machine's disk (any other spec may
# download a multi-GB CUDA build).
pip install torch==2.13.0
pip install -r "$reqs"
touch "$stamp"
