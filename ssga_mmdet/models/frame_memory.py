"""The queue-like memory bank of the paper's 'Efficiency' property: each frame is computed
once, when it is the current frame, and its features are then reused by the next l frames."""
import random
from collections import deque
from typing import List, Optional

from ..stage_order import stage_order
from .frame_objects import NeighbourFrame


class FrameMemory:
    """The last ``capacity`` frames of the video being detected, oldest first.

    It resets when the video changes or a video starts again (frame_id 0), so nothing of one
    video reaches the next; it only ever holds frames pushed before the current one, so no
    future frame can be read.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.frames = deque(maxlen=capacity)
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

    def push(self, frame: NeighbourFrame) -> None:
        """Store the frame just detected (``frame.frame_id`` set)."""
        self.frames.append(frame)
        self.last_frame_id = frame.frame_id

    def neighbours(self, current: NeighbourFrame, num: int, order: str = 'descending',
                   rng: Optional[random.Random] = None) -> List[NeighbourFrame]:
        """The ``num`` most recent past frames in stage order, padded with ``current`` (the
        current frame itself) at the start of a video, as in training."""
        if num == 0:
            return []
        past = list(self.frames)[-num:]
        past += [current] * (num - len(past))
        positions = stage_order([f.frame_id for f in past], current.frame_id, order, rng)
        return [past[p] for p in positions]
