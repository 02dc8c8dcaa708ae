"""Track ids: the same contact keeps its id from frame to frame.

Online, frame by frame (so a recording and a live stream number their tracks alike): the
forces of a new frame are matched to the tracks seen in the last :data:`MEMORY_FRAMES`
frames by least total distance along the wire (Hungarian assignment,
``scipy.optimize.linear_sum_assignment``), a pair being allowed only when the position
moved by at most ``max_drift_mm_per_frame`` per frame since the track was last seen plus
:data:`GATE_SLACK_MM`, and, in 2D, when both push to the same side. A force matched to no
track starts a new one; a track unseen for longer than the memory ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["GATE_SLACK_MM", "MEMORY_FRAMES", "WINDOW_GATE_MM", "Track", "TrackLinker"]

GATE_SLACK_MM = 3.0
"""Beyond the drift bound, what a position estimate may move by between frames (the
position intervals of weak forces are several mm wide)."""
WINDOW_GATE_MM = 8.0
"""How far (mm) the estimator's own earlier placement of a contact may be from a track's
last position and still continue it: less than the 10 mm default spacing of contacts."""
MEMORY_FRAMES = 3
"""A track unseen for more frames than this ends; a contact seen again later is new."""


@dataclass
class Track:
    """One contact over the frames it was seen in (indices into the sequence): a summary
    of constant size, whatever the number of frames."""

    track_id: int
    first_frame: int = -1
    last_frame: int = -1
    frames_seen: int = 0
    s_mm_first: float = math.nan
    s_mm_last: float = math.nan
    side_last: float = 0.0  # 2D: sign of the normal part
    magnitude_sum_mN: float = 0.0
    max_magnitude_mN: float = 0.0
    # where the estimator placed it in the frames up to its last one (frame -> s_mm);
    # emptied when the track ends
    path: dict[int, float] = field(default_factory=dict)

    @property
    def mean_magnitude_mN(self) -> float:
        return self.magnitude_sum_mN / max(self.frames_seen, 1)

    def add(self, frame: int, s_mm: float, side: float, magnitude_mN: float,
            earlier: dict[int, float] | None) -> None:
        if self.frames_seen == 0:
            self.first_frame, self.s_mm_first = frame, s_mm
        self.last_frame, self.s_mm_last, self.side_last = frame, s_mm, side
        self.frames_seen += 1
        self.magnitude_sum_mN += magnitude_mN
        self.max_magnitude_mN = max(self.max_magnitude_mN, magnitude_mN)
        self.path = {**(earlier or {}), frame: s_mm}


class TrackLinker:
    """Assigns track ids frame by frame.

    Parameters
    ----------
    max_drift_mm_per_frame : float
        How far (mm) a contact may move along the wire between consecutive frames.

    Attributes
    ----------
    tracks : list of Track
        Every track so far, in id order (ended ones keep their summary only).
    """

    def __init__(self, max_drift_mm_per_frame: float) -> None:
        self.drift = float(max_drift_mm_per_frame)
        self.tracks: list[Track] = []
        self._live: dict[int, Track] = {}  # the tracks a new frame may continue
        self._next = 1

    def link(self, frame: int, s_mm: np.ndarray, side: np.ndarray,
             magnitude_mN: np.ndarray, earlier: list | None = None) -> list[int]:
        """Track ids (K,) for the forces of frame ``frame`` at arclengths ``s_mm`` (K,),
        pushing to ``side`` (K,) (2D: sign of the normal part; 0 in 3D).

        ``earlier`` (K,), optional: per force a ``{frame: s_mm}`` of where the estimator
        itself placed the same contact in earlier frames (a window of frames), or None.
        A track whose own placements share frames with it is then matched on the median
        distance over those frames, up to :data:`WINDOW_GATE_MM`: that holds when a weak
        contact's estimate moves by more than the drift gate from frame to frame, since
        both windows saw the same frames.
        """
        s_mm = np.asarray(s_mm, dtype=float)
        self._prune(frame)
        live = [t for t in self._live.values() if t.last_frame < frame]
        ids = [0] * len(s_mm)
        earlier = earlier or [None] * len(s_mm)
        if live and len(s_mm):
            cost = np.full((len(s_mm), len(live)), np.inf)
            for j, t in enumerate(live):
                gate = self.drift * (frame - t.last_frame) + GATE_SLACK_MM
                dist = np.abs(s_mm - t.s_mm_last)
                same_side = (side * t.side_last) >= 0
                ok = (dist <= gate) & same_side
                for k, e in enumerate(earlier):
                    shared = sorted(set(e or {}) & set(t.path))
                    if shared and same_side[k]:
                        d_e = float(np.median([abs(e[f] - t.path[f]) for f in shared]))
                        if d_e <= WINDOW_GATE_MM:
                            ok[k], dist[k] = True, min(d_e, dist[k])
                cost[ok, j] = dist[ok]
            big = 1e6
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
            for r, c in zip(rows, cols, strict=True):
                if np.isfinite(cost[r, c]):
                    ids[r] = live[c].track_id
        for k in range(len(s_mm)):
            if ids[k] == 0:
                track = Track(self._next)
                self._next += 1
                self.tracks.append(track)
                self._live[track.track_id] = track
                ids[k] = track.track_id
            self._live[ids[k]].add(frame, float(s_mm[k]), float(side[k]),
                                   float(magnitude_mN[k]), earlier[k])
        return ids

    def _prune(self, frame: int) -> None:
        """End the tracks unseen for more than :data:`MEMORY_FRAMES` frames."""
        for tid in [tid for tid, t in self._live.items()
                    if frame - t.last_frame > MEMORY_FRAMES]:
            self._live.pop(tid).path = {}
