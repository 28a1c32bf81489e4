"""The `gtsjax` command line.

Each command's options are one frozen dataclass (the config travels into result files as a dict);
argparse reads them. Known errors (bad track file, bad checkpoint, ...) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


class UserError(Exception):
    """An error caused by the user's input: printed as one line, exit status 2."""


def check_count(flag: str, value) -> None:
    """UserError unless an optional count option (`--substeps`, `--devices`) is unset or >= 1."""
    if value is not None and value < 1:
        raise UserError(f"{flag}: expected a count >= 1, got {value}")


def _known_errors():
    errs = [UserError, OSError]  # OSError: missing / unreadable / not-a-directory paths
    from gtsjax.track.geometry import TrackError

    errs.append(TrackError)
    try:
        from gtsjax.rl.checkpoint import CheckpointError

        errs.append(CheckpointError)
    except ImportError:
        pass
    return tuple(errs)


def _add_track_args(p):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--track", default="expressway",
                   help="built-in track name ('expressway', 'procedural:SEED')")
    g.add_argument("--track-file", default=None, help="TUMFTM CSV file x_m,y_m,w_tr_right_m,w_tr_left_m")


def _load_track(args):
    from gtsjax.track import get_track

    return get_track(args.track_file if args.track_file else args.track)


def cmd_bench(args):
    check_count("--chunk", args.chunk)
    check_count("--repeats", args.repeats)
    if not 1 <= args.car_steps < 1e15:  # NaN fails too
        raise UserError(f"--car-steps: expected a number of car-steps in [1, 1e15), got {args.car_steps}")
    if args.what == "sim":
        from gtsjax.devices import cpu_cores, request_cpu_devices

        check_count("--devices", args.devices)
        check_count("--substeps", args.substeps)
        # Default: one CPU device per core, unless JAX_NUM_CPU_DEVICES or XLA_FLAGS' host device
        # count say otherwise, or jax has already started (then: the devices it has); on a GPU
        # host, its GPUs.
        set_by_env = bool(os.environ.get("JAX_NUM_CPU_DEVICES")) or (
            "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""))
        if args.devices is not None or not set_by_env:
            try:
                request_cpu_devices(args.devices or cpu_cores())  # before jax starts (read once)
            except RuntimeError:
                pass  # jax already runs: what it has is checked below
        import jax

        have = jax.device_count()
        n_dev = have if args.devices is None else args.devices
        if n_dev > have:
            raise UserError(f"--devices {n_dev}: this process has {have} {jax.default_backend()} devices"
                            + (" (jax had started before the request)" if jax.default_backend() == "cpu" else ""))
        if jax.default_backend() == "cpu" and n_dev > cpu_cores():
            print(f"gtsjax: note: {n_dev} CPU devices on {cpu_cores()} cores share them", file=sys.stderr)
        from gtsjax.bench.sim import DEFAULT_CONFIGS, bench_sim

        configs = DEFAULT_CONFIGS
        if args.quick:
            configs = ((4, 20, 1), (4, 20, 0))
        rows = bench_sim(_load_track(args), configs=configs, chunk=args.chunk, repeats=args.repeats,
                         devices=(1, n_dev) if n_dev > 1 else (1,),
                         **({} if args.substeps is None else {"substeps": args.substeps}))
    elif args.what == "sac":
        from gtsjax.rl.bench import bench_replay_insert, bench_sac

        # The insert first, before the SAC runs allocate: a call of 0.03-0.12 ms (by host) is
        # sensitive to the process's state (one run after the SAC benchmark read 0.19 ms;
        # docs/benchmarks.md).
        insert = {"impl": "replay_insert", "capacity": 1_000_000, "rows": 80,
                  **{k: round(float(v), 4) for k, v in bench_replay_insert().items()}}
        rows = bench_sac() + [insert]
    elif args.what == "fuzz":
        from gtsjax.bench.fuzz import fuzz

        rows = [fuzz(_load_track(args), car_steps=args.car_steps)]
    else:  # pragma: no cover - argparse restricts choices
        raise UserError(f"unknown benchmark {args.what}")
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(", ".join(f"{k}={v}" for k, v in r.items()))


def cmd_figures(args):
    from gtsjax.vehicle.figures import PUBLISHED, published_figures

    print(json.dumps({"model": published_figures(), "published": PUBLISHED}, indent=None if args.json else 2))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gtsjax", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    b = sub.add_parser("bench", help="benchmarks (docs/benchmarks.md)")
    b.add_argument("what", choices=["sim", "sac", "fuzz"])
    b.add_argument("--json", action="store_true", help="print one JSON list")
    b.add_argument("--quick", action="store_true", help="small configurations only")
    b.add_argument("--chunk", type=int, default=50, help="steps per timed chunk")
    b.add_argument("--repeats", type=int, default=5)
    b.add_argument("--car-steps", type=float, default=1e6, help="fuzz: car-steps to run")
    b.add_argument("--substeps", type=int, default=None,
                   help="sim only: physics substeps per 0.1 s step (default: the env's, 5; "
                        "docs/benchmarks.md compares 10)")
    b.add_argument("--devices", type=int, default=None,
                   help="sim: also run every configuration sharded over this many devices, or the "
                        "largest count that divides its groups (default: one CPU device per core, "
                        "or the GPUs; 1: one device only)")
    _add_track_args(b)
    b.set_defaults(fn=cmd_bench)

    f = sub.add_parser("figures", help="the car model against its published figures")
    f.add_argument("--json", action="store_true")
    f.set_defaults(fn=cmd_figures)


    for register in _register_commands():
        register(sub)
    return ap


def _register_commands():
    """Each concept's module adds its own sub-commands (train/eval, lap/raceline, record/replay)."""
    from gtsjax.logging import cli as logging_cli
    from gtsjax.opponents import cli as opponents_cli
    from gtsjax.rl import cli as rl_cli

    return [opponents_cli.register, rl_cli.register, logging_cli.register]


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        args.fn(args)
    except _known_errors() as e:
        print(f"gtsjax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gtsjax: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
