#!/usr/bin/env bash
# Quick start, command 1: set up, then run paper Example 1 on the MuJoCo plant.
# Extra arguments go to `mjtrack run` (e.g. --plant kinematic). Set-up says what
# it installs; the run shows its progress and ends with a summary.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "demo: mjtrack run scenarios/paper_example1.toml --out out/paper_example1 $*" >&2
# (a child, not exec: the run's "whole command" time counts from its own start, not from the set-up's)
.venv/bin/mjtrack run scenarios/paper_example1.toml --out out/paper_example1 "$@"
