#!/usr/bin/env bash
# The prosthesis controller in its own network namespace, talking DDS to the simulator and the human
# controller over a veth pair / a delayed, lossy TAP link, in realtime mode (needs root):
#   sudo ./ros2_ws/netns_experiment.sh [--steps 50] [--delays-ms 0 1 2 5 10] [--losses-pct 1 5 20] [--json FILE]
# See bench/netns_experiment.py. The Python script removes its namespace and links itself (after each run,
# on errors and signals); this trap is the second line: it removes the namespace and link named after
# the script's pid if anything is left.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
cd "$here/.."
py=""
cleanup() {
  if [ -n "$py" ]; then
    kill -TERM "$py" 2>/dev/null || true
    wait "$py" 2>/dev/null || true
    ip netns del "biped_pros_$py" 2>/dev/null || true
    ip link del "bpr$((py % 10000))a" 2>/dev/null || true
  fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM HUP
python bench/netns_experiment.py "$@" &
py=$!
set +e
wait "$py"
code=$?
set -e
wait "$py" 2>/dev/null || true
py_done=$py
py=""
# nothing should be left; say so if something is
if ip netns list | grep -q "biped_pros_$py_done"; then
  echo "netns_experiment.sh: namespace biped_pros_$py_done was left behind; removing it" >&2
  ip netns del "biped_pros_$py_done" || true
fi
exit "$code"
