#!/usr/bin/env bash
# The README's demo command: generates a bag of a moving humanoid, replays it through
# jointed_motion_replay, prints recovered lengths beside the truth and writes plots.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
mkdir -p "$repo/.colcon"
# shellcheck source=bootstrap.sh
source "$repo/scripts/bootstrap.sh"
cd "$repo"
exec python -m jointed_motion_ros.tools.demo --output "${1:-demo_output}"
