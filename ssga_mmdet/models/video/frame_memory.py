"""The queue-like memory bank of the paper's 'Efficiency' property: each frame is computed
once, when it is the current frame, and what it leaves is then reused by the next frames."""
import random
from collections import deque
from typing import Any, List, Optional

from ...stage_order import pad_references, stage_order


class FrameMemory:
    """What the last ``capacity`` frames of the video being detected left, oldest first.

    It resets when the video changes or a video starts again (frame_id 0), so nothing of one
    video reaches the next; it only ever holds frames pushed before the current one, so no
    future frame can be read. The entries are the method's own (SSGA: ``NeighbourFrame``).
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.frames = deque(maxlen=capacity)  # (frame_id, entry)
        self.video_id = None
        self.last_frame_id = None

    def __len__(self) -> int:
        return len(self.frames)

    def reset(self) -> None:
        self.frames.clear()
        self.video_id = None
        self.last_frame_id = None

    def start_frame(self, video_id, frame_id: int) -> None:
        """Called before a frame is detected: resets at a video boundary and refuses frames
        that go back in time within a video (the memory would then hold future frames)."""
        if video_id != self.video_id or frame_id == 0:
            self.reset()
            self.video_id = video_id
        elif frame_id <= self.last_frame_id:
            raise ValueError(
                f'video {video_id}: frame {frame_id} after frame {self.last_frame_id}; online '
                f'inference needs each video in increasing frame order')

    def push(self, entry: Any, frame_id: int) -> Optional[Any]:
        """Store what the frame just detected leaves for the next ones. Returns the entry
        dropped to make room for it (the oldest frame's, or ``entry`` itself with no
        capacity), which the memory no longer holds, or None."""
        dropped = None
        if len(self.frames) == self.capacity:
            dropped = self.frames[0][1] if self.frames else entry
        self.frames.append((frame_id, entry))
        self.last_frame_id = frame_id
        return dropped

    def neighbours(self, current: Any, frame_id: int, num: int, order: str = 'descending',
                   rng: Optional[random.Random] = None) -> List[Any]:
        """The ``num`` most recent past frames in stage order, padded with ``current`` (the
        current frame's own entry) at the start of a video, as in training."""
        if num == 0:
            return []
        recent = list(self.frames)[len(self.frames) - min(num, len(self)):]
        padded = pad_references(recent, (frame_id, current), num)
        positions = stage_order([f for f, _ in padded], frame_id, order, rng)
        return [padded[p][1] for p in positions]
