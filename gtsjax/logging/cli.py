"""`gtsjax record` and `gtsjax replay` (registered by gtsjax.cli through `register`)."""

from __future__ import annotations

import json
import sys


def _known(e) -> Exception:
    from gtsjax.cli import UserError

    return UserError(str(e))


def cmd_record(args):
    from gtsjax.logging.record import RecordConfig, record

    cfg = RecordConfig(out=args.out, driver=args.driver, track=args.track, track_file=args.track_file,
                       scenario=args.scenario, episodes=args.episodes, steps=args.steps,
                       seed=args.seed, chunk=args.chunk, flush_every=args.flush_every)
    print(json.dumps(record(cfg)))


def cmd_replay(args):
    from gtsjax.logging.mcap_io import LogReadError, read_log
    from gtsjax.logging.replay import export_html, serve

    try:
        log = read_log(args.file)
    except LogReadError as e:
        raise _known(e) from None
    if not log.episodes:
        raise _known(f"{log.problem}; no complete step to replay" if log.problem
                     else f"{args.file}: no complete step in this log")
    if log.problem:
        print(f"gtsjax: warning: {log.problem}", file=sys.stderr)
    if args.export:
        n = export_html(log, args.export, stride=args.stride)
        print(json.dumps({"html": args.export, "bytes": n}))
        return
    serve(log, host=args.host, port=args.port)


def register(sub):
    from gtsjax.cli import _add_track_args

    r = sub.add_parser("record", help="record episodes to an MCAP log (docs/logging.md)")
    r.add_argument("--driver", default="ai",
                   help="the ego's driver: 'ai', 'random', or a directory with a trained policy")
    _add_track_args(r)
    r.add_argument("--scenario", default="stage2", choices=["stage1", "stage2", "stage3", "A", "B"])
    r.add_argument("--episodes", type=int, default=1)
    r.add_argument("--steps", type=int, default=1000, help="control steps per episode (0.1 s each)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--chunk", type=int, default=100, help="steps per device call")
    r.add_argument("--flush-every", type=int, default=1, help="chunks between writer flushes")
    r.add_argument("--out", required=True, help="the .mcap file to write")
    r.set_defaults(fn=cmd_record)

    p = sub.add_parser("replay", help="replay an MCAP log in a viser web page, or export HTML")
    p.add_argument("file", help="a log written by `gtsjax record`")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: local only)")
    p.add_argument("--port", type=int, default=8080, help="port (0 = any free port)")
    p.add_argument("--export", default=None, metavar="FILE.html",
                   help="write one self-contained HTML file instead of serving")
    p.add_argument("--stride", type=int, default=2, help="--export: keep every n-th step")
    p.set_defaults(fn=cmd_replay)
