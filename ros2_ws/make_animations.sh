#!/usr/bin/env bash
# Regenerate the README animations from two recorded runs of the node graph:
#   docs/walk_tuned.gif    the default run (tuned gains, 50 steps, -2 deg/s on the torso roll rate at t = 0)
#   docs/walk_initial.gif  the same start with the initial gains xi0 (unstable orbit: falls after ~10 steps)
#   ./ros2_ws/make_animations.sh            # ~2 min of runs + ~1 min of drawing; bags in a temporary directory
#   KEEP_BAGS=DIR ./ros2_ws/make_animations.sh   # keep the two bags in DIR/tuned and DIR/initial
# Prints the summary of the default run (pasted into the README). GIFs: 480 x 252 pixels (--dpi 60), < 2 MB.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
set -euo pipefail
cd "$here/.."
work="${KEEP_BAGS:-$(mktemp -d /tmp/biped-animations.XXXXXX)}"
[ -n "${KEEP_BAGS:-}" ] || trap 'rm -rf "$work"' EXIT
mkdir -p "$work" docs

./ros2_ws/run_walking.sh --bag "$work/tuned" --log-dir "$work/logs-tuned"
biped-animate "$work/tuned" --out docs/walk_tuned.gif --fps 10 --speed 2 --dpi 60 \
  --title "tuned gains: 50 steps, -2 deg/s on the torso roll rate at t = 0 (2x speed)"

code=0
./ros2_ws/run_walking.sh --gains initial --bag "$work/initial" --log-dir "$work/logs-initial" || code=$?
[ "$code" -eq 1 ] || { echo "make_animations: the initial-gains run was expected to fall (exit 1), got exit $code" >&2; exit 2; }
biped-animate "$work/initial" --out docs/walk_initial.gif --fps 10 --speed 1 --dpi 60 \
  --title "initial gains xi0: same start; the unstable orbit diverges and the robot falls (1x speed)"
ls -l docs/walk_tuned.gif docs/walk_initial.gif
