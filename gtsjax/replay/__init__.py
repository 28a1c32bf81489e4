"""Replay storage: a device-resident FIFO ring buffer (`buffer`)."""

from gtsjax.replay.buffer import (
    ReplayState,
    Transition,
    add,
    add_jit,
    can_sample,
    init,
    is_full,
    nbytes,
    sample,
)

__all__ = ["ReplayState", "Transition", "add", "add_jit", "can_sample", "init", "is_full", "nbytes", "sample"]
