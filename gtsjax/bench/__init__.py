"""Benchmarks behind `gtsjax bench ...` (figures recorded in docs/benchmarks.md)."""

import statistics
import time

import jax


def interleaved_windows(steps: dict, seconds: float, repeats: int) -> dict:
    """{name: [calls/s in window 1, ..., window `repeats`]} of each `carry = step(carry)`, timed in
    alternating windows (window i of every step follows window i of the one before), so that
    machine noise hits every implementation alike; `seconds` is each step's total timed budget."""
    carries, n = {}, {}
    for name, (step, carry) in steps.items():
        carry = step(carry)  # warm-up (compile)
        jax.block_until_ready(carry)
        t0 = time.perf_counter()
        carry = step(carry)
        jax.block_until_ready(carry)
        n[name] = max(1, int(seconds / repeats / max(time.perf_counter() - t0, 1e-6)))
        carries[name] = carry
    rates = {name: [] for name in steps}
    for _ in range(repeats):
        for name, (step, _) in steps.items():
            carry = carries[name]
            t0 = time.perf_counter()
            for _ in range(n[name]):
                carry = step(carry)
            jax.block_until_ready(carry)
            rates[name].append(n[name] / (time.perf_counter() - t0))
            carries[name] = carry
    return rates


def interleaved_rates(steps: dict, seconds: float, repeats: int) -> dict:
    """Median calls/s of each step over its `interleaved_windows` (the ratio is what the
    benchmark is for)."""
    return {name: statistics.median(r) for name, r in interleaved_windows(steps, seconds, repeats).items()}


def window_ratios(a: list, b: list) -> list:
    """[min, median, max] of a[i] / b[i], the ratio within each round i of `interleaved_windows`:
    how far the host's noise moves a ratio of medians."""
    r = [x / y for x, y in zip(a, b, strict=True)]
    return [round(min(r), 3), round(statistics.median(r), 3), round(max(r), 3)]
