"""Replay storage: a device-resident FIFO ring buffer (`buffer`), sampled one step or n steps at a time."""

from gtsjax.replay.buffer import (
    ReplayState,
    Transition,
    add,
    add_jit,
    bootstrap_discount,
    can_sample,
    init,
    is_full,
    nbytes,
    sample,
    sample_nstep,
)

__all__ = ["ReplayState", "Transition", "add", "add_jit", "bootstrap_discount", "can_sample", "init", "is_full", "nbytes", "sample", "sample_nstep"]
