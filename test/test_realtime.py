"""Real-time pacing (blocks due, catch-up, gaps) and the built-in profiles."""

import pytest

from crank_sim.profiles import PROFILES
from crank_sim.realtime import NS, SamplePacer, stream_epoch_ns


def pacer(**kw):
    args = dict(fs=20000.0, block_samples=200, max_catch_up=0.5, epoch_ns=10 * NS,
                next_index=1)
    args.update(kw)
    return SamplePacer(**args)


def test_epoch_is_the_whole_second():
    assert stream_epoch_ns(12 * NS + 999_999_999) == 12 * NS


def test_one_block_per_period_on_time():
    p = pacer()
    assert p.plan(10 * NS + 5_000_000) == (0, 0)  # 100 samples due: not a full block
    assert p.plan(10 * NS + 10_000_000) == (1, 0)
    p.advance(200)
    assert p.plan(10 * NS + 15_000_000) == (0, 0)
    assert p.deadline_misses == 0


def test_catch_up_after_a_short_stall_then_gap_after_a_long_one():
    p = pacer()
    blocks, skipped = p.plan(10 * NS + 100_000_000)  # 100 ms late: 10 blocks due
    assert (blocks, skipped) == (10, 0) and p.deadline_misses == 1 and p.gaps == 0
    p.advance(blocks * 200)
    blocks, skipped = p.plan(10 * NS + 2_100_000_000)  # a 2 s stall
    assert blocks == 50  # max_catch_up 0.5 s of blocks at once
    assert skipped == 150 * 200  # 200 blocks due, 50 simulated, the rest skipped
    assert p.gaps == 1 and p.gap_samples == skipped
    p.advance(blocks * 200)
    assert p.lag_seconds(10 * NS + 2_100_000_000) < 0.01  # back on time, gap reported


@pytest.mark.parametrize("name", list(PROFILES))
def test_profiles_are_within_the_command_ranges(name):
    prof = PROFILES[name]
    for t in (0.0, 1.5, 4.0, 9.0, 17.0):
        speed, load = prof.command_at(t)
        assert 0 <= speed <= 8000 and 0 <= load <= 1


def test_runup_schedule():
    prof = PROFILES["runup"]
    assert prof.command_at(0.5) == (1000.0, 1.0)
    assert prof.command_at(2.0) == (6000.0, 1.0)
    assert prof.command_at(9.0) == (1000.0, 1.0)
    assert prof.command_at(16.5) == (1000.0, 1.0)  # repeats
