#!/usr/bin/env bash
# Replay a recorded bag into the ROS 2 graph with its original timing (raw bytes, /clock included).
#   ./ros2_ws/replay.sh BAG [--rate R] [--topics T ...] [--loop] [--wait-for-subscribers S] [--delay S]
# Runs in the current ROS_DOMAIN_ID (set it to the domain of the nodes to re-drive). Ctrl-C stops.
# Controller regression replay (a fresh node in a fresh domain, lockstep, commands compared; exit 0/1/2):
#   ./ros2_ws/replay.sh BAG --compare human_controller|prosthesis_controller [--params FILE]
# Details: python -m biped_bag.player --help, and the docstring of src/biped_bag/player.py.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
exec python -m biped_bag.player "$@"
