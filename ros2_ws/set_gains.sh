#!/usr/bin/env bash
# Set parameters of a running node from a ROS parameter YAML file, printing accepted/rejected per
# parameter (the node validates; controller gains take effect at the next impact).
#   ROS_DOMAIN_ID=<the run's id> ./ros2_ws/set_gains.sh NODE FILE.yaml [--atomic] [--timeout S]
# A file that changes output_degree (phase-scheduled gains, docs/output_degree.md) is sent atomically.
# Exit: 0 all accepted, 1 a rejection, 2 node not found / bad file.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
exec python -m biped_ros.set_gains "$@"
