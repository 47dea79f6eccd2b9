"""Evaluation-only what-ifs on a finished bench folder: static Easy/Hard BEV@0.5 AP40 as is,
(a) extra labels (paired with no GT car) removed, (b) poor static Easy cars made hits (their
paired label's box replaced by the GT box, score kept), (a+b); and where extras rank by score."""
import sys, json, logging, dataclasses
import numpy as np
from pathlib import Path
logging.disable(logging.WARNING)
sys.path.insert(0, str(Path(__file__).resolve().parent))
import autolabel_robust as bench
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.export_gt import read_true_poses
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.autolabel.run import label_path
from vsrd.calibration import match_labels
from vsrd.evaluation import evaluate_frames
name = "2013_05_28_drive_0000_sync"
W = Path(sys.argv[3]) if len(sys.argv) > 3 else Path("/tmp/robust/w/data")
data, out = sys.argv[1], Path(sys.argv[2])
exact = read_kitti360(W / "exact", name)
gt = read_kitti360_ground_truth(W / data, name); poses = read_true_poses(W / data, name)
recs = [json.loads(p.read_text()) for p in sorted(Path(out, "targets", name).glob("*.json"))]
frames = sorted({f for r in recs for f in r["group_frames"]})
truth, moving = bench.frame_truth(exact, gt, poses, frames)
preds = [read_kitti_labels(label_path(out, name, f)) if label_path(out, name, f).is_file() else [] for f in frames]
m = match_labels(truth, preds, moving)
def ap(p):
    a = evaluate_frames(truth, p, gt_moving=moving, objects="static").ap["AP40"]["bev"]["0.5"]
    return a["easy"], a["hard"]
extra = {(x.frame, x.prediction) for x in m if x.truth < 0}
poor, hit_scores, poor_scores = {}, [], []
for x in m:
    if x.truth < 0 or x.moving: continue
    t = truth[x.frame][x.truth]
    if t.box2d[3] - t.box2d[1] <= bench.EASY_MIN_HEIGHT: continue
    if x.bev_iou >= 0.5: hit_scores.append(x.confidence)
    else: poor[(x.frame, x.prediction)] = t; poor_scores.append(x.confidence)
ex_scores = [x.confidence for x in m if x.truth < 0]
def drop_extra(p):
    return [[l for j, l in enumerate(fr) if (i, j) not in extra] for i, fr in enumerate(p)]
def fix_poor(p):
    return [[dataclasses.replace(l, dimensions=poor[(i, j)].dimensions, location=poor[(i, j)].location,
             rotation_y=poor[(i, j)].rotation_y) if (i, j) in poor else l for j, l in enumerate(fr)]
            for i, fr in enumerate(p)]
print(data, out.name, "frames", len(frames), "labels", sum(map(len, preds)))
print("as is          E/H %.1f/%.1f" % ap(preds))
print("(a) no extras  E/H %.1f/%.1f" % ap(drop_extra(preds)))
print("(b) poor->hit  E/H %.1f/%.1f" % ap(fix_poor(preds)))
print("(a+b)          E/H %.1f/%.1f" % ap(drop_extra(fix_poor(preds))))
hs = np.array(hit_scores)
print(f"scores: hits n={len(hs)} median {np.median(hs):.2f}; poor n={len(poor_scores)} median {np.median(poor_scores):.2f}; "
      f"extras n={len(ex_scores)} median {np.median(ex_scores):.2f}")
print("extras above the median hit score:", sum(s > np.median(hs) for s in ex_scores),
      " above hits' 25th pct:", sum(s > np.percentile(hs, 25) for s in ex_scores))
print("extra scores sorted:", " ".join(f"{s:.2f}" for s in sorted(ex_scores, reverse=True)))
