"""Visual reports: boxes on frames, rendered instance masks, bird's-eye views, diagnostics, and
one static HTML page per sequence (``vsrd visualize``, or :func:`build_report` from Python).

Output of ``build_report(sequence, labels_dir, out_dir, ...)`` (returns ``out_dir/index.html``)::

    out_dir/index.html                       summary, evaluation tables, one section per target
    out_dir/images/sequence.webp             animated overview of the labelled frames
    out_dir/images/<frame>_overlay.png       boxes on the target frame (image size)
    out_dir/images/<frame>_masks.png         input masks above rendered masks (paper Fig. 5 style)
    out_dir/images/<frame>_bev.png           bird's-eye view, target camera frame, ego path
    out_dir/images/<frame>_diagnostics.png   loss curves, confidence per instance
    out_dir/images/<frame>_group_<f>.png     boxes carried to other frames of the target's group

Decisions:

- Colours: ground truth red and predictions blue (as in the paper's figures), pseudo labels
  green; instance colours from a fixed 20-colour palette by instance id, so a car keeps its
  colour in every picture. The front (heading) face carries a cross; scores are written beside
  the boxes (pseudo labels above, predictions below).
- Boxes are drawn by their 12 edges (plus the two front diagonals), each clipped at the near
  plane before projection and then to the image: boxes reaching behind the camera are right.
- Ground truth drawn = cars with both a mask in the frame and a 3D box (what the evaluator
  counts, :func:`vsrd.data.export_gt.frame_ground_truth`).
- Rendered masks default to the exact silhouettes of the record's cuboids; the auto-labeler's
  own renderer (``mask_renderer="scene"``) gives the soft NeuS labels but cannot show the
  residual field, which target records do not store.
- The page links only files under ``out_dir`` (relative paths) and is refused if a link is
  missing; a target whose files are unreadable gets a red note and a logged warning.
"""

from vsrd.report.build import ReportConfig, build_report

__all__ = ["ReportConfig", "build_report"]
