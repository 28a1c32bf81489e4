"""`gtsjax lap`: the built-in AI (or the scripted driver) on a track, against the QSS lap time.

    gtsjax lap --track expressway --json
    gtsjax lap --track-file tracks/Spa.csv --driver ai --pace 1.0 --laps 3 --json

prints ONE JSON object: track, length_m, driver, pace, laps_completed, lap_times_s (flying laps
after a flying start), qss_lap_time_s (the quasi-steady-state limit on the racing line),
wall_contact_s, car_contact_s, max_lateral_error_m (from the line the driver follows),
max_sideslip_rad, spin. A file that is not a valid track: one error line, exit status 2.

    gtsjax raceline --track-file tracks/Spa.csv --reference tracks/Spa_raceline.csv --json

prints the racing line's QP statistics and QSS lap time, and with --reference the mean / max
distance to that line and the ratio of summed squared curvature (ours / reference).
"""

from __future__ import annotations

import json


def cmd_lap(args) -> None:
    from gtsjax.cli import UserError, _load_track, check_count

    if args.laps < 1:
        raise UserError(f"--laps must be >= 1, got {args.laps}")
    if args.pace is not None and not (0.1 <= args.pace <= 1.5):
        raise UserError(f"--pace must be in [0.1, 1.5], got {args.pace}")
    check_count("--substeps", args.substeps)
    track = _load_track(args)  # TrackError -> one line, exit 2 (gtsjax.cli.main)

    from gtsjax.opponents.ai import DEFAULT_PACE, ai_driver, ai_driver_params, drive_laps, qss_profile
    from gtsjax.opponents.scripted import centre_line_driver_params, scripted_driver

    _, _, prof = qss_profile(track)
    if args.driver == "ai":
        pace = DEFAULT_PACE if args.pace is None else args.pace
        res = drive_laps(track, ai_driver_params(track, pace=pace), laps=args.laps, driver=ai_driver,
                         substeps=args.substeps)
    else:
        pace = 1.0 if args.pace is None else args.pace
        res = drive_laps(track, centre_line_driver_params(track), laps=args.laps,
                         driver=scripted_driver, paces=[pace], substeps=args.substeps)
    car = res["cars"][0]
    out = {"track": res["track"], "length_m": res["length_m"], "driver": args.driver,
           "pace": pace, "substeps": res["substeps"], "laps_completed": car["laps_completed"], "lap_times_s": car["lap_times_s"],
           "qss_lap_time_s": round(prof.lap_time, 3), "wall_contact_s": car["wall_contact_s"],
           "car_contact_s": car["car_contact_s"], "max_lateral_error_m": car["max_lateral_error_m"],
           "max_sideslip_rad": car["max_sideslip_rad"], "spin": car["spin"]}
    if args.json:
        print(json.dumps(out))
    else:
        print(", ".join(f"{k}={v}" for k, v in out.items()))


def cmd_raceline(args) -> None:
    import numpy as np

    from gtsjax.cli import UserError, _load_track
    from gtsjax.opponents.limits import speed_profile, vehicle_limits
    from gtsjax.opponents.raceline import compare_lines, racing_line

    track = _load_track(args)
    if args.margin < 0 or args.car_width < 0:
        raise UserError("--margin and --car-width must be >= 0")
    line = racing_line(track, car_width=args.car_width, margin=args.margin)
    prof = speed_profile(line.kappa, line.ds, vehicle_limits())
    out = {"track": track.name, "length_m": round(float(track.length), 1),
           "n_points": track.n_points, "car_width_m": args.car_width, "margin_m": args.margin,
           "qp_iterations": line.iterations, "line_length_m": round(float(line.ds.sum()), 1),
           "qss_lap_time_s": round(prof.lap_time, 3),
           "inside_bounds": bool(np.all(line.offset <= line.upper + 1e-9)
                                 and np.all(line.offset >= line.lower - 1e-9))}
    if args.reference:
        from pathlib import Path

        from gtsjax.track.io import _read_text  # same file errors as the track loader

        path = Path(args.reference)
        text = _read_text(path)
        rows = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        try:
            ref = np.array([[float(t) for t in ln.split(",")[:2]] for ln in rows])
        except ValueError:
            raise UserError(f"{path}: not a racing-line CSV (x_m,y_m)") from None
        if ref.ndim != 2 or ref.shape[0] < 8 or ref.shape[1] != 2:
            raise UserError(f"{path}: not a racing-line CSV (x_m,y_m) with at least 8 points")
        cmp = compare_lines(track, line, ref)
        ref_prof = _profile_of(ref - np.asarray(track.origin, np.float64))
        out.update({"ref_mean_dist_m": round(cmp["mean_dist_m"], 3),
                    "ref_max_dist_m": round(cmp["max_dist_m"], 3),
                    "ksq_ratio": round(cmp["ksq_ratio"], 4),
                    "ref_qss_lap_time_s": round(ref_prof.lap_time, 3)})
    print(json.dumps(out) if args.json else ", ".join(f"{k}={v}" for k, v in out.items()))


def _profile_of(xy):
    from gtsjax.opponents.limits import speed_profile, vehicle_limits
    from gtsjax.opponents.raceline import _spline_curvature

    kappa, ds = _spline_curvature(xy)
    return speed_profile(kappa, ds, vehicle_limits())


def register(subparsers) -> None:
    """Add `gtsjax lap` to the `gtsjax` command line (called by gtsjax.cli)."""
    from gtsjax.cli import _add_track_args

    p = subparsers.add_parser("lap", help="the built-in AI's laps against the QSS lap time")
    _add_track_args(p)
    p.add_argument("--driver", choices=["ai", "scripted"], default="ai")
    p.add_argument("--pace", type=float, default=None,
                   help="pace factor (ai: on the QSS profile, default the AI's 0.93; scripted: 1.0)")
    p.add_argument("--laps", type=int, default=1, help="flying laps to drive")
    p.add_argument("--substeps", type=int, default=None,
                   help="physics substeps per 0.1 s step (default: the env's, 5; 10 until session 12)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(fn=cmd_lap)

    from gtsjax.opponents.raceline import DEFAULT_CAR_WIDTH, DEFAULT_MARGIN

    r = subparsers.add_parser("raceline", help="the minimum-curvature racing line and its QSS lap")
    _add_track_args(r)
    r.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                   help="free space between the car's side and the wall, m")
    r.add_argument("--car-width", type=float, default=DEFAULT_CAR_WIDTH, help="car width, m")
    r.add_argument("--reference", default=None,
                   help="a reference line CSV (x_m,y_m, e.g. TUM's NAME_raceline.csv) to compare with")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(fn=cmd_raceline)
