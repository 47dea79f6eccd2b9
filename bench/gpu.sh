#!/usr/bin/env bash
# GPU bench of vsrd in one script (issue 13): about 10 minutes on one GPU, everything it
# measured in ONE file.
#
#   bash bench/gpu.sh [RESULT_FILE]        (default: $OUT/vsrd_gpu_bench.txt, else /tmp/...)
#
# Environment: PYTHON (default: python; vsrd importable), WORK (scratch, default /tmp/vsrd-gpu).
# For a CPU smoke test of the script itself only (numbers meaningless): DEVICE=cpu,
# SYNTH_ARGS="--frames 16 --parked-cars 4 --moving-cars 0 --half-resolution", FAST_STEPS=5,
# PAPER_STEPS=3, TRAIN_STEPS=4.
# Stages, each under its own time limit so the whole stays within 10 minutes:
#   1. `vsrd synth` default sequence (60 frames, 1408x376, 16 parked + 2 moving cars, seed 0);
#   2. `fast` (default preset) on every target, --device cuda: s/target, AP;
#   3. full `paper` (3000 steps) on 2 targets spread over the sequence, as two processes on the
#      one GPU at once (shards 0/2 and 1/2, one target each): s/target of each process, and AP
#      of both presets on those targets' group frames;
#   4. detector training on ground-truth labels: images/s (from log.csv).
# AP on the 2 paper targets' frames counts few ground-truth boxes, so the devkit's default
# threshold walk caps it near n/40 (the evaluator warns in the file); compare the two presets'
# rows on those frames with each other only.
# A stage that runs out of time is recorded as such in the result file (never extrapolated).
# Checked end to end on the CPU with the smoke settings below (Tue Dec 15 2026, CLI of merge
# ee34def: options first, then the preset); never run on a GPU yet.
# Goals on an H100 (issue 13): fast <= 1 s per target; paper <= 3 minutes per target.
set -uo pipefail

PYTHON=${PYTHON:-python}
WORK=${WORK:-/tmp/vsrd-gpu}
RESULT=${1:-${OUT:-/tmp}/vsrd_gpu_bench.txt}
SEQ=2013_05_28_drive_0000_sync
DEVICE=${DEVICE:-cuda}
SYNTH_ARGS=${SYNTH_ARGS:-}
FAST_STEPS=${FAST_STEPS:+--config.optim.steps $FAST_STEPS}
PAPER_STEPS=${PAPER_STEPS:+--config.optim.steps $PAPER_STEPS --config.optim.warmup-steps $((PAPER_STEPS / 3))}
TRAIN_STEPS=${TRAIN_STEPS:-200}
mkdir -p "$WORK" "$(dirname "$RESULT")"
: > "$RESULT"
say() { echo "$*" | tee -a "$RESULT"; }
stage() {  # stage NAME LIMIT_S COMMAND...: run, record wall seconds and exit status
  local name=$1 limit=$2; shift 2
  local start end rc
  start=$(date +%s.%N)
  timeout "$limit" "$@" > "$WORK/$name.log" 2>&1
  rc=$?
  end=$(date +%s.%N)
  local wall
  wall=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')
  say "stage $name: wall ${wall} s, exit $rc$([ $rc = 124 ] && echo ' (TIMED OUT: incomplete)')"
  tr '\r' '\n' < "$WORK/$name.log" | grep -v '^\s*$' | tail -n 3 | sed 's/^/    /' | tee -a "$RESULT"
  eval "WALL_$name=$wall; RC_$name=$rc"
}

say "# vsrd GPU bench, $(date -u)"
say "host: $(hostname); $(nproc) cores"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | sed 's/^/gpu: /' | tee -a "$RESULT"
$PYTHON -c "import torch, vsrd; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'available', torch.cuda.is_available(), 'vsrd', vsrd.__file__)" 2>&1 | tee -a "$RESULT"

stage synth 120 $PYTHON -m vsrd synth --root "$WORK/data" $SYNTH_ARGS
stage export_gt 60 $PYTHON -m vsrd export-gt --root "$WORK/data" --sequence $SEQ --out "$WORK/gt" --no-progress

rm -rf "$WORK/fast" "$WORK/paper0" "$WORK/paper1" "$WORK/detector"
stage fast 150 $PYTHON -m vsrd autolabel --root "$WORK/data" --sequence $SEQ --out "$WORK/fast" \
  --device $DEVICE --no-progress --overwrite fast $FAST_STEPS

# Two paper targets at once, one per process (the GPU is far from full with one).
start=$(date +%s.%N)
for shard in 0 1; do
  timeout 330 $PYTHON -m vsrd autolabel --root "$WORK/data" --sequence $SEQ --out "$WORK/paper$shard" \
    --device $DEVICE --shard $shard/2 --max-targets 1 --spread-targets --no-progress --overwrite paper $PAPER_STEPS \
    > "$WORK/paper$shard.log" 2>&1 &
done
wait
say "stage paper (2 processes at once, 1 target each, 3000 steps): wall $(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }') s"
tail -n 2 "$WORK/paper0.log" "$WORK/paper1.log" | sed 's/^/    /' | tee -a "$RESULT"

# Detector training images/s on ground-truth labels (small backbone, 200 steps).
stage train 120 $PYTHON -m vsrd train --root "$WORK/data" --sequences $SEQ --labels "$WORK/gt" \
  --out "$WORK/detector" --steps $TRAIN_STEPS --batch-size 8 --backbone small --workers 4

# Everything measured, from the records, into the one result file.
WALL_FAST=${WALL_fast:-nan} $PYTHON - "$WORK" "$SEQ" >> "$RESULT" 2>&1 <<'PY'
import csv, json, os, statistics, sys
from pathlib import Path
work, seq = Path(sys.argv[1]), sys.argv[2]
sys.path.insert(0, str(Path("bench").resolve()))
from autolabel_speed import evaluate  # AP40 Easy/Hard at 0.5, static and all cars
from vsrd.data.export_gt import read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth

sequence = read_kitti360(work / "data", seq)
ground_truth = read_kitti360_ground_truth(work / "data", seq)  # evaluation only
true_poses = read_true_poses(work / "data", seq)  # evaluation only

def records(out):
    folder = out / "targets" / seq
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))] if folder.is_dir() else []

def cell(pair):
    return "/".join("-" if v is None else f"{v:.1f}" for v in pair)

def line(name, out, frames, recs):
    if not recs:
        print(f"| {name} | 0 targets | not measured (no record) |")
        return
    ap = evaluate(sequence, ground_truth, true_poses, out, frames)
    seconds = [r["seconds"] for r in recs]
    print(f"| {name} | {len(recs)} | {statistics.median(seconds):.2f} | {max(seconds):.2f} | "
          f"{statistics.mean(r['steps'] for r in recs):.0f} | {cell(ap['static']['bev'])} | "
          f"{cell(ap['static']['3d'])} | {cell(ap['all']['bev'])} | {cell(ap['all']['3d'])} |")

fast = records(work / "fast")
paper = records(work / "paper0") + records(work / "paper1")
print("\n| run | targets | median optimisation s/target | max | steps | static BEV@0.5 E/H | static 3D@0.5 E/H | all BEV@0.5 E/H | all 3D@0.5 E/H |")
print("|---|---|---|---|---|---|---|---|---|")
fast_frames = sorted({f for r in fast for f in r.get("group_frames", [])})
line("fast, all targets", work / "fast", fast_frames, fast)
paper_frames = sorted({f for r in paper for f in r.get("group_frames", [])})
for shard in (0, 1):
    recs = records(work / f"paper{shard}")
    line(f"paper, process {shard}", work / f"paper{shard}",
         sorted({f for r in recs for f in r.get("group_frames", [])}), recs)
if paper_frames:
    line("fast on the paper targets' frames", work / "fast", paper_frames, fast)
if fast:
    print(f"\nfast whole run (reading the sequence, every target, scoring, writing): "
          f"{float(os.environ['WALL_FAST']) / len(fast):.2f} s/target over {len(fast)} targets")
log = work / "detector" / "log.csv"
if log.is_file():
    rows = list(csv.DictReader(log.open()))
    print(f"\ndetector training: {rows[-1]['images_per_second']} images/s at step {rows[-1]['step']} "
          f"(mean over the run so far, incl. start-up)")
else:
    print("\ndetector training: not measured (no log.csv)")
PY
say "result file: $RESULT"
