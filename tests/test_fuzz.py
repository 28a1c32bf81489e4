"""Random, extreme and non-finite actions never make the state non-finite (the 1e6 car-step run
is `gtsjax bench fuzz`, recorded in docs/benchmarks.md)."""

from gtsjax.bench.fuzz import fuzz


def test_fuzzed_actions_keep_every_state_finite(expressway):
    out = fuzz(expressway, car_steps=2e4, n_egos=32, n_opp=1, chunk=100)
    assert out["car_steps"] >= 2e4
    assert out["all_finite"]
    assert not out["negative_speed_seen"]
    assert out["nonfinite_actions_replaced"] > 0  # the fuzzer did send NaN/inf
