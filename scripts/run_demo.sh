#!/usr/bin/env bash
# Set up .venv/ if needed, then run the demo: the bundled sample bag (samples/rendered_stereo)
# replayed through the live stereo_node, its outputs recorded to out/demo/outputs (MCAP), PNG
# previews in out/demo/previews, one summary line. Arguments go to python -m orstereo_ros.demo.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_env.sh
exec .venv/bin/python -m orstereo_ros.demo "$@"
