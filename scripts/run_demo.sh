#!/usr/bin/env bash
# Set up .venv/ if needed, then run the demo on the bundled Middlebury 2014 Motorcycle pair:
# messages -> synchronizer -> SGBM -> DisparityImage + PointCloud2 -> out/demo/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_env.sh
exec .venv/bin/python -m orstereo_ros.demo "$@"
