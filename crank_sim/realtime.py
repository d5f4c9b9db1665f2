"""Real-time pacing of the sample stream: how many blocks are due, and gaps.

Pure logic (no rclpy) so that it can be tested without a clock. Sample ``n``
is due at ``epoch + n / fs`` (ns integers, no float drift). Every published
block starts one sample after the previous one; when the process falls more
than ``max_catch_up`` behind (CPU starved, stopped in a debugger), the
schedule skips ahead and the skipped span is reported as a gap, never hidden.
"""

from __future__ import annotations

from dataclasses import dataclass

NS = 1_000_000_000


def stream_epoch_ns(now_ns: int) -> int:
    """The stream epoch for a start at ``now_ns``: the whole second at or before it."""
    return (now_ns // NS) * NS


@dataclass
class SamplePacer:
    """Decide how many whole blocks to simulate at each timer tick.

    Args:
        fs: sample rate, Hz (an integer number of samples per second is exact).
        block_samples: samples per published block.
        max_catch_up: largest lag, s, simulated at once; beyond it a gap is taken.
        epoch_ns: stream epoch, ns on the publishing clock.
        next_index: index of the next sample to simulate.
    """

    fs: float
    block_samples: int
    max_catch_up: float
    epoch_ns: int
    next_index: int
    gaps: int = 0
    gap_samples: int = 0
    deadline_misses: int = 0

    def due_index(self, now_ns: int) -> int:
        """Index of the last sample whose time has come at ``now_ns``."""
        return int((now_ns - self.epoch_ns) * self.fs // NS)

    def plan(self, now_ns: int) -> tuple[int, int]:
        """(blocks to simulate now, samples skipped as a gap) at clock time ``now_ns``.

        A tick that finds more than one block due counts a deadline miss (the
        previous tick was late or slow); a lag beyond ``max_catch_up`` skips.
        """
        lag = self.due_index(now_ns) + 1 - self.next_index
        if lag < self.block_samples:
            return 0, 0
        blocks = lag // self.block_samples
        skipped = 0
        limit = max(1, int(self.max_catch_up * self.fs) // self.block_samples)
        if blocks > 1:
            self.deadline_misses += 1
        if blocks > limit:
            skipped = (blocks - limit) * self.block_samples
            self.next_index += skipped
            self.gaps += 1
            self.gap_samples += skipped
            blocks = limit
        return blocks, skipped

    def advance(self, samples: int) -> None:
        """Record that ``samples`` samples were simulated and published."""
        self.next_index += samples

    def lag_seconds(self, now_ns: int) -> float:
        """How far the published stream is behind the clock, s (<= one block when on time)."""
        return (self.due_index(now_ns) + 1 - self.next_index) / self.fs
