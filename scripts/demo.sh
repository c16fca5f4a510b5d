#!/usr/bin/env bash
# Quick start, command 1: set up, then run paper Example 1 on the MuJoCo plant.
# Extra arguments go to `mjtrack run` (e.g. --plant kinematic).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/mjtrack run scenarios/paper_example1.toml --out out/paper_example1 "$@"
