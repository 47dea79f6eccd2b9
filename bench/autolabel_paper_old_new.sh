#!/bin/bash
# Seconds per `paper` residual step, two checkouts one process after the other (old, then new),
# on the scene of bench/autolabel_paper_steps.py (8 cars, 17 views).
#
#   bash bench/autolabel_paper_old_new.sh OLD_CHECKOUT NEW_CHECKOUT [THREADS] [CHUNK_THREADS]
#
# e.g. `git worktree add /tmp/old db3454c` then `bash bench/autolabel_paper_old_new.sh /tmp/old .`
# Rows: 20 steps right after the warm-up (1000+), then six points of the schedule x 4 steps.
# The new checkout's rows run with the compiled residual kernel (`--compiled on`, paper's
# default there); an old checkout without that flag takes its own defaults. Prints the bench's
# lines with the time and load average around each run; JSON under /tmp/vsrd-old-new-*.json.
set -euo pipefail
OLD=$(cd "$1" && pwd); NEW=$(cd "$2" && pwd); THREADS=${3:-2}; CHUNKS=${4:-2}
PYTHON=${PYTHON:-python}
COMMON="--cutoffs 20 --ray-chunks 125 --chunk-threads $CHUNKS --threads $THREADS"
run() {  # name checkout extra-arguments...
  local name=$1 dir=$2; shift 2
  echo "== $name $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)"
  (cd "$dir" && PYTHONPATH=src $PYTHON bench/autolabel_paper_steps.py $COMMON "$@" \
     --json "/tmp/vsrd-old-new-$name.json" 2>&1 | grep "^step")
}
run new20 "$NEW" --at 1000 --steps 20 --compiled on
run old20 "$OLD" --at 1000 --steps 20
run new6 "$NEW" --at 1000 1400 1800 2200 2600 2990 --steps 4 --compiled on
run old6 "$OLD" --at 1000 1400 1800 2200 2600 2990 --steps 4
echo "== end $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)"
