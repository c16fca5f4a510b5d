#!/usr/bin/env bash
# Create .venv (if missing) and install mjtrack into it, editable, with the
# test extras. Idempotent: a second run only checks that the install is there
# (and prints nothing). A first run says what it does on stderr: one line per
# package pip collects (about 75 on a fresh machine, 1-2 minutes); pip's
# full output goes to .venv/pip-install.log.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
say() { echo "setup: $*" >&2; }
if [ ! -x .venv/bin/python ]; then
  say "creating .venv with $("$PY" --version 2>&1) ($(command -v "$PY"))"
  "$PY" -m venv .venv
fi
stamp=.venv/.mjtrack-installed
log=.venv/pip-install.log
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  say "installing mjtrack (editable) with its test extras into .venv; pip's log: $log"
  .venv/bin/python -m pip install --quiet --upgrade pip >"$log" 2>&1 || true
  start=$SECONDS
  # One line per package as pip collects it, then the summary; errors verbatim.
  if ! PYTHONUNBUFFERED=1 .venv/bin/python -m pip install --progress-bar off -e ".[test]" 2>&1 | tee -a "$log" | awk '
      /^Obtaining / { print "setup: reading mjtrack'"'"'s requirements"; fflush(); next }
      /^Collecting / { n++; printf "setup:   [%3d] %s\n", n, $2; fflush(); next }
      /^Processing .*\.whl/ { n++; f = $2; sub(/.*\//, "", f); sub(/-[0-9].*/, "", f)
                                printf "setup:   [%3d] %s (local wheel)\n", n, f; fflush(); next }
      /^ *Downloading .*MB\)$/ { s = $(NF-1) " " $NF; gsub(/[()]/, "", s); printf "setup:         downloading %s\n", s; fflush(); next }
      /^Installing collected packages/ { printf "setup: unpacking %d packages ...\n", n; fflush(); next }
      /^Successfully installed/ { printf "setup: installed %d packages\n", NF - 2; fflush(); next }
      /^(ERROR|error)/ { print; fflush() }' >&2; then
    say "pip failed; the last lines of $log:"
    tail -n 20 "$log" >&2
    exit 1
  fi
  touch "$stamp"
  say "done in $((SECONDS - start)) s: .venv/bin/mjtrack"
fi
