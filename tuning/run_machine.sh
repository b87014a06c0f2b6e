#!/usr/bin/env bash
# The tuning behind the shipped presets quadratic-N10000-L{0,1,4,16}, sized for a 2-core CPU machine:
# for each filter given, stage 1 (spin-up) -> L0 preset -> stage 2 at levels 1, 4, 16 -> presets and
# Optuna's plots. Resumable: rerun the same command after a stop (finished trials are kept).
#   bash tuning/run_machine.sh fmf sif-ode     (one process per call: run two calls for two cores)
# Then the default-vs-preset check on fresh seeds: bash tuning/check_machine.sh FILTER...
set -euo pipefail
G=${GENFILTER:-.venv/bin/genfilter}
DIR=tuning/quadratic-N10000
TRIALS1=${TRIALS1:-5}              # stage 1 trials (the first is the defaults)
SEEDS=${SEEDS:-1000,1001}          # tuning seeds (common random numbers for every trial)
mkdir -p "$DIR/plots"
for f in "$@"; do
  # a tuner of this filter still running (from an earlier call) finishes first
  while pgrep -f "genfilter tune .*--filter $f " > /dev/null; do sleep 15; done
  S="sqlite:///$DIR/$f.db"
  # the CPU machine's caps on the most expensive dimensions (the declared spaces reach further)
  CAP=(--space width=int-log:32:128 --space batch_size=int-log:128:512)
  case $f in
    krf) CAP+=(--space spinup_iters=int-log:500:2000) ;;
    sbf) CAP+=(--space spinup_iters=int-log:100:400 --space steps=int:10:30) ;;
    otf) CAP+=(--space spinup_iters=int-log:200:1000) ;;
    *)   CAP+=(--space spinup_iters=int-log:1000:3000) ;;
  esac
  common=(--filter "$f" -N 10000 --dim 10 --steps 20 --seeds "$SEEDS" --storage "$S" --threads 1)
  $G tune stage1 "${common[@]}" --trials "$TRIALS1" "${CAP[@]}"
  $G tune preset "${common[@]}"
  $G tune report "${common[@]}" --out "$DIR/plots" > "$DIR/report-$f.txt"
  for L in 1 4 16; do
    t=3; if [[ $L != 1 || $f == krf || $f == sbf ]]; then t=2; fi   # stage 2 trials (first: the defaults)
    ob=int-log:64:512; if [[ $f == sbf ]]; then ob=int-log:16:128; fi
    $G tune stage2 "${common[@]}" --budget $L --trials "$t" --space online_batch_size=$ob
    $G tune preset "${common[@]}" --budget $L
    $G tune report "${common[@]}" --budget $L --out "$DIR/plots" >> "$DIR/report-$f.txt"
  done
done
