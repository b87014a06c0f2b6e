#!/usr/bin/env bash
# Each filter's shipped presets against its defaults on fresh seeds (never used in tuning), N = 10^4,
# the 20-step cycle; rows added to tuning/quadratic-N10000/check-FILTER.json. An entry judged worse than the
# defaults (paired, > 2 s.e.) is replaced by them (--gate; the rejected entry stays in its source).
#   bash tuning/check_machine.sh fmf otf
set -euo pipefail
G=${GENFILTER:-.venv/bin/genfilter}
DIR=tuning/quadratic-N10000
CHECK_SEEDS=${CHECK_SEEDS:-2000-2003}
LEVELS=${LEVELS:-0,1,4,16}
for f in "$@"; do
  presets=$(echo "$LEVELS" | tr ',' '\n' | sed 's/^/quadratic-N10000-L/' | paste -sd,)
  $G tune check --filter "$f" -N 10000 --dim 10 --steps 20 --seeds "$CHECK_SEEDS" --threads 1 \
     --preset "$presets" --json "$DIR/check-$f.json" --out "$DIR/check-runs" --gate
done
