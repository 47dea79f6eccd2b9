"""How well a parked car's candidate boxes fit the car's masks over its whole track.

Track fusion (:mod:`vsrd.autolabel.track_fusion`) chooses, per parked car, one of the boxes its
targets fitted. Each target saw the car only in its own views (its sources, 16 frames around
it); the car's track may span many more. :class:`TrackMaskFit` scores every candidate against
all of them: the view-consistency score (:func:`vsrd.autolabel.view_confidence.score_view_consistency`,
the robust confidence: the median over views of the IoU of the box's projection, ground
clearance allowed for, with the car's mask box, cut edges read as bounds) over every frame in
which the car has a mask, projected by the recorded poses. A box a metre too deep or too short
fits the near frames of the track badly however well it fits its own target's views.

Frames are read from the track-repaired sequence the targets were planned on
(``run.as_labeled``), with the source views' mask limits; at most ``max_frames`` per car, spread
evenly over its track, so a car seen for thousands of frames costs what one seen for 64 does.
"""

from __future__ import annotations

import numpy as np

from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.targets import Target, spread_evenly, track_frames
from vsrd.autolabel.track_fusion import TrackBox
from vsrd.autolabel.view_confidence import score_view_consistency
from vsrd.autolabel.views import RefinedMasks, load_views, view_instances
from vsrd.data.sequence import Sequence

MAX_TRACK_FRAMES = 64
"""The most frames of a car's track its candidate boxes are scored on."""


class TrackMaskFit:
    """Callable ``(instance_id, boxes) -> (N,)`` fit in [0, 1] of each candidate box (given in
    the aligned frame of ``boxes[0]``'s target, ``TrackBox.reference_*``) to the instance's
    masks over its track; all zeros for an instance with no mask in any frame.

    Args:
        sequence: the track-repaired sequence the targets were planned on.
        config: the run's configuration (mask limits, piece fraction, cut edges, clearance,
            the confidence's reduction over views).
        max_frames: the most frames scored per car (spread evenly over its track).
    """

    def __init__(self, sequence: Sequence, config: AutolabelConfig, max_frames: int = MAX_TRACK_FRAMES):
        self.sequence = sequence
        self.config = config
        self.max_frames = max_frames
        self.masks = RefinedMasks.of_config(sequence, config)
        self._tracks: dict[int, list[int]] | None = None

    def track_frames(self, instance_id: int) -> list[int]:
        """The frames (sorted) where the instance has a mask passing the source views' limits.
        The first call refines every frame once, keeping only which ids each holds."""
        if self._tracks is None:
            ids_by_frame = {}
            for frame in self.sequence.frame_indices:
                ids_by_frame[frame] = tuple(view_instances(self.masks, frame, False, self.config.targets))
                self.masks.forget_before(frame + 1)
            self._tracks = track_frames(ids_by_frame)
        return self._tracks.get(instance_id, [])

    def __call__(self, instance_id: int, boxes: list[TrackBox]) -> np.ndarray:
        frames = self.track_frames(instance_id)
        if not frames or not boxes:
            return np.zeros(len(boxes))
        if len(frames) > self.max_frames:
            frames = spread_evenly(frames, self.max_frames)
        robust = self.config.robust
        reference = boxes[0].target_frame
        target = Target(self.sequence.name, reference, (reference,), (), (instance_id,))
        views = load_views(self.sequence, target, tuple(frames), self.config.targets, with_sdfs=False,
                           masks=self.masks,
                           cut_edge_px=robust.cut_edge_px if robust.confidence_cut_edges else 0,
                           border_cut_bounds=robust.border_cut_bounds and robust.confidence_cut_edges)
        self.masks.forget_before(frames[0])
        centre = np.array([b.reference_centre for b in boxes], dtype=np.float64)
        size = np.array([b.size_lhw for b in boxes], dtype=np.float64)
        yaw = np.array([b.reference_yaw for b in boxes], dtype=np.float64)
        return score_view_consistency(centre, size, yaw, (instance_id,) * len(boxes), views, self.config)
