#!/usr/bin/env bash
# The README's test command: builds everything it needs from nothing, then runs the whole suite.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
mkdir -p "$repo/.colcon"
# shellcheck source=bootstrap.sh
source "$repo/scripts/bootstrap.sh"
# Our own DDS domain, on this machine only, so parallel runs never cross-talk.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 101 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$repo"
exec python -m pytest test "$@"
