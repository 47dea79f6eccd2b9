"""Monocular 3D car detector trained on KITTI-format labels (the paper's second stage, Sec. 3.2.2).

A CenterNet-style detector of the MonoFlex/MonoDLE family in plain PyTorch:

- :mod:`~vsrd.detector.model`: backbone (EfficientNet-Lite0 with ImageNet weights from the
  ``pretrained`` extra, :mod:`~vsrd.detector.efficientnet`, or a from-scratch GroupNorm ResNet)
  + top-down neck to stride 4 + heads
  (heatmap of projected 3D centres, 2D box, centre offset, log depth with uncertainty,
  dimensions as a sigmoid lerp in the paper's car range, multibin alpha, confidence).
- :mod:`~vsrd.detector.label_filter`: which labelled cars are targets and which are ignore
  regions (the same rule for pseudo labels and ground truth).
- :mod:`~vsrd.detector.recipes`: the ``gpu`` (default) and ``cpu`` training recipes.
- :mod:`~vsrd.detector.targets`: label -> target encoding and head -> box decoding
  (yaw = alpha + atan2(x, z) of the decoded centre: through the viewing ray).
- :mod:`~vsrd.detector.loss`: focal heatmap loss (unweighted) + MonoDIS disentangled corner
  loss and the other regression terms, each instance's loss x its label confidence; confidence
  head trained by BCE towards exp(-stop_gradient(L_box)). Score = centre score x confidence.
- :mod:`~vsrd.detector.augment`, :mod:`~vsrd.detector.dataset`: resize / crop / flip that
  update the intrinsics; samples from any :class:`~vsrd.data.sequence.Sequence` + label folder.
- :mod:`~vsrd.detector.train`, :mod:`~vsrd.detector.checkpoint`,
  :mod:`~vsrd.detector.infer`: AdamW + cosine, resume, CSV log, DDP, bf16 on GPU; predictions.
- :mod:`~vsrd.detector.toy`: a flat-shaded box scene for tests.

Decisions the paper leaves open (recorded here and in ``config.py``):

- Depth is predicted at a reference focal length (``z f_ref / fx``), so resize augmentation and
  other cameras (KITTI vs KITTI-360 fine-tuning) keep apparent size and depth consistent.
- The location group of the disentangled loss uses the centre decoded from the predicted offset
  and depth; the orientation group uses the true bin's residual and the true viewing ray.
- Confidence weighting multiplies every regression term (corners, depth, offset, 2D box,
  orientation bin and residual) and is normalised by the number of positives, not by the sum of
  weights; the confidence-head BCE is not weighted by default (``weight_confidence_loss_by_label``).
"""
