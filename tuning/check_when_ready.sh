#!/usr/bin/env bash
# Run each filter's check at the given levels as soon as its presets at those levels are shipped.
#   LEVELS=16 bash tuning/check_when_ready.sh sif-ode krf ...
set -uo pipefail
LEVELS=${LEVELS:-16}
ready() { .venv/bin/python - "$1" "$LEVELS" <<'PY'
import json, sys
from pathlib import Path
f, levels = sys.argv[1], sys.argv[2].split(",")
here = Path("src/genfilter/presets")
ok = all(f in json.loads((here / f"quadratic-N10000-L{L}.json").read_text()).get("filters", {})
         if (here / f"quadratic-N10000-L{L}.json").exists() else False for L in levels)
sys.exit(0 if ok else 1)
PY
}
for f in "$@"; do
  until ready "$f"; do sleep 30; done
  LEVELS=$LEVELS bash tuning/check_machine.sh "$f" || echo "check of $f failed" >&2
done
