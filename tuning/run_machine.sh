#!/usr/bin/env bash
# The tuning behind the shipped presets quadratic-N10000-L{0,1,4,16}, sized for a 2-core CPU machine:
# for each filter given, stage 1 (spin-up) -> L0 preset -> stage 2 at levels 1, 4, 16 -> presets and
# Optuna's plots (tuning/tune_one.sh). Resumable: rerun the same command after a stop (finished trials
# are kept). One process per call: run two calls for two cores, e.g.
#   bash tuning/run_machine.sh fmf sif-ode sif-sde otf &  bash tuning/run_machine.sh krf sbf
# Then the default-vs-preset check on fresh seeds: bash tuning/check_machine.sh FILTER...
set -uo pipefail
for f in "$@"; do
  # a tuner of this filter still running (from an earlier call) finishes first
  while pgrep -f "genfilter tune .*--filter $f " > /dev/null; do sleep 15; done
  bash tuning/tune_one.sh "$f" || echo "run_machine.sh: tuning $f stopped (see above); going on with the next filter" >&2
done
