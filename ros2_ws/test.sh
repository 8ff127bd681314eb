#!/usr/bin/env bash
# The test command of the README: bootstraps .venv if needed, then runs the suite.
#   ./ros2_ws/test.sh            # the fast set: everything but the tests marked slow, on 2 workers (<= 5 min on 2 cores)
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
# Two pytest-xdist workers (the machine's two cores; tests/conftest.py keeps module fixtures on one worker and
# tests/domains.py gives each worker its own ROS domains). BIPED_TEST_WORKERS=0 (or -p no:xdist) runs in this
# process; a -n of yours wins.
has_n=0
for a in "${args[@]}"; do case "$a" in -n|-n*|--numprocesses*|no:xdist|-pno:xdist) has_n=1 ;; esac; done
workers="${BIPED_TEST_WORKERS:-2}"
if [ "$has_n" = 0 ] && [ "$workers" != 0 ]; then
  args=(-n "$workers" --dist loadgroup "${args[@]}")
fi
exec python -m pytest "${args[@]}"
