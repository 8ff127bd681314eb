#!/usr/bin/env bash
# The test command of the README: bootstraps .venv if needed, then runs the suite.
#   ./ros2_ws/test.sh            # the fast set: everything but the tests marked slow (<= 5 min on 2 cores)
#   ./ros2_ws/test.sh --all      # everything, the slow numerical checks included (what CI runs)
#   ./ros2_ws/test.sh -m "not ros" tests/biped_core   # any pytest arguments (a -m of yours replaces the default)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck disable=SC1091
source "$here/bootstrap.sh"
cd "$here/.."
# A unique domain per run so parallel runs (and other developers' graphs) never cross-talk.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 90) + 5 ))}"  # Fast DDS: valid ids on Linux are 0..101
args=()
all=0
has_marker=0
for a in "$@"; do
  case "$a" in
    --all) all=1 ;;
    -m|-m*) has_marker=1; args+=("$a") ;;
    *) args+=("$a") ;;
  esac
done
if [ "$all" = 1 ]; then
  # The long property-based runs too (tests/conftest.py reads this).
  export BIPED_TEST_PROFILE=all
elif [ "$has_marker" = 0 ]; then
  args=(-m "not slow" "${args[@]}")
fi
exec python -m pytest "${args[@]}"
