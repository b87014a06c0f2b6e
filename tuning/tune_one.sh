#!/usr/bin/env bash
# One filter's tuning (called by run_machine.sh; stops at the first failing step).
set -euo pipefail
G=${GENFILTER:-.venv/bin/genfilter}
DIR=tuning/quadratic-N10000
TRIALS1=${TRIALS1:-4}              # stage 1 trials (the first is the defaults)
SEEDS=${SEEDS:-1000,1001}          # tuning seeds (common random numbers for every trial)
PRESET_FLAGS=${PRESET_FLAGS:-}     # --force: rewrite the preset entries (a re-tune in a fresh study)
LEVELS2=${LEVELS2-1 4 16}          # stage-2 budget levels (LEVELS2= : stage 1 and the level-0 preset only)
f=$1
TOP=3
case $f in   # the slowest filters on this machine: fewer trials (the first stage-2 trial is the defaults)
  sbf) TRIALS1=${TRIALS1_SBF:-3}; TOP=1 ;;
  otf) TRIALS1=${TRIALS1_OTF:-3}; TOP=1 ;;
esac
mkdir -p "$DIR/plots"
S="sqlite:///$DIR/$f.db"
# the CPU machine's caps on the most expensive dimensions (the declared spaces reach further)
# (SBF's batch counts trajectories of K time rows each: its declared 16:128 stays, and its default 32 with it)
CAP=(--space width=int-log:32:128)
case $f in
  sbf) ;;
  *)   CAP+=(--space batch_size=int-log:128:512) ;;
esac
case $f in
  krf) CAP+=(--space spinup_iters=int-log:500:2000) ;;
  sbf) CAP+=(--space spinup_iters=int-log:100:400 --space steps=int:10:30) ;;
  otf) CAP+=(--space spinup_iters=int-log:200:1000) ;;
  *)   CAP+=(--space spinup_iters=int-log:1000:3000) ;;
esac
common=(--filter "$f" -N 10000 --dim 10 --steps 20 --seeds "$SEEDS" --storage "$S" --threads 1)
# settings added after a filter's stage-1 study ran: stage 2 keeps the behaviour its spin-up was tuned with
# (the level-0 preset pins the same)
PIN=()
case $f in
  sbf) PIN=(--set smoothing=0) ;;
esac
$G tune stage1 "${common[@]}" --trials "$TRIALS1" "${CAP[@]}"
$G tune preset "${common[@]}" --confirm-top $TOP $PRESET_FLAGS      # level 0: the top 3 stage-1 trials frozen over the cycle; the best
$G tune report "${common[@]}" --out "$DIR/plots" > "$DIR/report-$f.txt"
for L in $LEVELS2; do
  t=${TRIALS2:-2}   # stage 2 trials per level (the first: the defaults)
  if [[ ($f == krf || $f == sbf) && $L != 1 ]]; then t=1; fi
  ob=int-log:64:512; if [[ $f == sbf ]]; then ob=int-log:16:128; fi
  $G tune stage2 "${common[@]}" --budget $L --trials "$t" --space online_batch_size=$ob "${PIN[@]}"
  $G tune preset "${common[@]}" --budget $L $PRESET_FLAGS
  $G tune report "${common[@]}" --budget $L --out "$DIR/plots" >> "$DIR/report-$f.txt"
done
