#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the demo on the embedded default world.
# Extra arguments go to "mesh-mcl demo" (see "mesh-mcl demo --help").
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/mesh-mcl demo "$@"
