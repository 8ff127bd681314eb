#!/usr/bin/env bash
# Run the walking graph: recorder + simulator + human controller + prosthesis controller, each its own process.
#   ./ros2_ws/run_walking.sh [--steps 50] [--gains tuned|initial|FILE] [--gait FILE]
#                            [--perturb-deg-s -2] [--perturb-component torso_roll|NAME|all]
#                            [--tune-after N [--tune-live]] [--mode lockstep|realtime] [--bag DIR | --no-bag]
#                            [--bag-clock sim|wall] [--foxglove [PORT]] [--help]
# Defaults: the tuned gains (ros2_ws/config/tuned.yaml), 50 steps, the paper's -2 deg/s on the torso roll rate
# (reading (a): one velocity component; 'all' is reading (b)). --tune-after N adds the BMI tuner node, which
# pushes the tuned gains once step N has begun (e.g. --gains initial --tune-after 3 --perturb-deg-s 0).
# Every run is recorded into ros2_ws/bags/<UTC time> unless --bag DIR or --no-bag is given; the bag is
# finalized however the run ends, and the last lines say where it is; in lockstep it is on sim time.
# --foxglove [PORT] (8765) serves the running graph live: open ws://localhost:PORT in Foxglove (docs/bags.md).
# Bootstraps .venv if needed. Uses the caller's ROS_DOMAIN_ID when set (so other tools can join),
# else a random one; discovery is localhost-only. Exit: 0 walked, 1 fell, 2 error, 128+N on signal N.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
cd "$here/.."
exec python -m biped_ros.run_walking "$@"
