"""KITTI-style 3D detection AP (Car; 2D, BEV and 3D overlaps; R40 and R11), vectorised in numpy.

Semantics follow the official KITTI object devkit (``evaluate_object.cpp``):

- Ground truth (GT) of the evaluated class counts unless it is too small (2D box height
  ``<= min_height``), too occluded or too truncated for the difficulty; then it is *ignored*.
  GT of a neighbouring class (Van for Car) and GT excluded by ``objects`` (static / moving) are
  ignored too. Other classes play no part.
- Detections of the evaluated class whose 2D box height is ``< min_height`` are ignored.
  (As in the devkit this height rule is checked first, for any class.)
- Matching walks the GT in file order; each GT takes one unassigned detection with overlap
  ``> overlap`` (strictly): when collecting scores, the highest-scoring one; when counting at a
  score threshold, the best-overlapping non-ignored one (else the first ignored one). A detection
  taken by an ignored GT, or an ignored detection taken by any GT, is consumed without counting;
  an ignored GT left without a detection is no false negative; an ignored detection left over is
  no false positive.
- Precision is measured at score thresholds taken from the true-positive scores, one per even
  recall step ``r_k = k / 40`` (41 slots), and made monotone (``p_k = max_{j >= k} p_j``).
  AP_R40 = mean of ``p_1 .. p_40``, AP_R11 = mean of ``p_0, p_4, .., p_40``; in percent.
  The thresholds come from the devkit's walk (:mod:`vsrd.recall_thresholds`), which caps AP40 at
  ``(n - 1) / 40`` when 40 or fewer GT boxes count (a warning says so); the ``uncapped`` option of
  ``EvaluationConfig.recall_thresholds`` takes the highest score reaching each step instead (not
  comparable with papers).

DontCare GT boxes act as in the devkit's 2D evaluation: a leftover detection whose 2D box lies
in a DontCare region by more than the overlap (intersection over the detection's area) is no
false positive. They play no part in BEV and 3D (the devkit's DontCare boxes have no 3D extent).
KITTI-360 ground truth has none.
"""

from vsrd.evaluation.average_precision import evaluate_frames, format_table
from vsrd.evaluation.config import (
    EASY,
    HARD,
    MODERATE,
    RECALL_SET_STEPS,
    Difficulty,
    EvaluationConfig,
    EvaluationResult,
    ObjectKind,
    overlap_key,
)
from vsrd.evaluation.files import (
    MOVING_FILE,
    evaluate_directories,
    label_key,
    pair_label_files,
    read_moving_flags,
    read_prediction_labels,
)

__all__ = [
    "EASY", "HARD", "MODERATE", "MOVING_FILE", "RECALL_SET_STEPS", "Difficulty", "EvaluationConfig",
    "EvaluationResult", "ObjectKind", "evaluate_directories", "evaluate_frames", "format_table",
    "label_key", "overlap_key", "pair_label_files", "read_moving_flags", "read_prediction_labels",
]
