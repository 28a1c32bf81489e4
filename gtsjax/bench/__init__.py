"""Benchmarks behind `gtsjax bench ...` (figures recorded in docs/benchmarks.md)."""

import statistics
import time

import jax


def interleaved_rates(steps: dict, seconds: float, repeats: int) -> dict:
    """Median calls/s of each `carry = step(carry)`, timed in alternating windows so that machine
    noise hits every implementation alike (the ratio is what the benchmark is for)."""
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
    return {name: statistics.median(r) for name, r in rates.items()}
