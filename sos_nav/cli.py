"""The ``sos-nav`` command: reproduce the paper's experiments, track trajectories, train RL agents.

    sos-nav lturn                                  # Table I: every shape round the L-turn
    sos-nav forest --runs 30 --workers 2           # Tables II and III: ours, RMP x2, circle CBF
    sos-nav forest --runs 4 --backend ray          # the same sweep on Ray (RAY_ADDRESS or local)
    sos-nav a1 --runs 20 --workers 2               # the walking A1 through random rooms
    sos-nav track --trajectory examples/forest_seed3_planned.csv --world forest --seed 3
    sos-nav track --trajectory path.csv --map grid.png --resolution 0.05   # a user's own map
    sos-nav track --trajectory route.csv --map map.yaml --interpolate linear --robot rectangle:0.6x0.4
    sos-nav train --algo ppo --filter              # PPO with the safety filter (sos_nav.train)
    sos-nav stress --scenarios sensor,combined --seeds 0-9 --workers 2   # the fault matrix (sos_nav.stress)
    sos-nav forest3d --runs 10                     # the SE(3) controller through 3D forests (sos_nav.forest3d)

Each command shows a progress bar, prints its tables and ends with the report's path.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from . import experiments, stress
from .evaluation import BACKENDS, METHODS, WORLDS, check_env_args, parse_env_args

PROG = "sos-nav"

#: ``--robot`` help: every accepted form.
ROBOT_HELP = (
    "the robot: a built-in name (rectangle, triangle, diamond, hexagon, ellipse; any case), rectangle:LxW, "
    "ellipse:LxW (full lengths, m, L along the body x axis), polygon:x,y;x,y;... (body frame, m; a non-convex "
    "outline is replaced by its convex hull, which certifies the same), or a robot file .toml/.yaml "
    "(shape, limits, margins; see envs.robot_spec) (default: rectangle, 0.63 m x 0.3 m)"
)


class CLIError(Exception):
    """A bad input, answered with one line on stderr and exit status 2."""


def _fail(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def _plain_negative_values(argv: list[str]) -> list[str]:
    """``--origin -1,0`` as ``--origin=-1,0``: argparse takes a value that starts with ``-`` and
    is not a plain number for an option."""
    out: list[str] = []
    k = 0
    while k < len(argv):
        if argv[k] == "--origin" and k + 1 < len(argv) and argv[k + 1].startswith("-"):
            out.append(f"--origin={argv[k + 1]}")
            k += 2
            continue
        out.append(argv[k])
        k += 1
    return out


def _robot(text: str | None, vertices: str | None = None):
    """``(robot for gym.make, env options from a robot file)``; CLIError on a bad robot."""
    from envs.robot_spec import parse_robot, vertices_robot
    from sos_safety import ConfigError, InputError

    try:
        spec = vertices_robot(vertices) if vertices is not None else parse_robot(text or "rectangle")
    except (ConfigError, InputError, ValueError) as err:
        raise CLIError(f"--robot{'-vertices' if vertices is not None else ''}: {err}") from None
    plain = vertices is None and not spec.env_kwargs and not spec.notes
    return (text if plain else spec.shape), dict(spec.env_kwargs)


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _common(p: argparse.ArgumentParser, methods: str, workers: int, out_name: str, out: str = "results") -> None:
    p.add_argument(
        "--methods", default=methods, help=f"comma-separated, from {', '.join(METHODS)} (default: {methods})"
    )
    p.add_argument("--workers", type=int, default=workers, help=f"parallel runs (default: {workers})")
    p.add_argument("--backend", choices=BACKENDS, default="process", help="process pool here, or Ray tasks")
    p.add_argument(
        "--env-arg", action="append", default=[], metavar="KEY=VALUE", help="env option, repeatable (JSON value)"
    )
    p.add_argument("--out", default=out, help=f"report folder (default: {out})")
    p.add_argument("--name", default=out_name, help=f"report file stem (default: {out_name})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{lturn,forest,a1,track,stress,forest3d,train}")

    p = sub.add_parser("lturn", help="Table I: solve times of the paper's four shapes and the rectangle in the L-turn")
    p.add_argument(
        "--robots", default=",".join(experiments.LTURN_ROBOTS), help="comma-separated robots (the --robot forms)"
    )
    _common(p, "sos", 2, "lturn")
    p.set_defaults(sub_parser=p)

    p = sub.add_parser("forest", help="Tables II and III: every method on the same forests")
    p.add_argument("--runs", type=int, default=30, help="forests per method (default: 30)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--robot", default="rectangle", help=ROBOT_HELP)
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per run")
    p.add_argument("--figure-seeds", type=int, default=2, help="forests drawn in the figure (default: 2)")
    _common(p, ",".join(experiments.FOREST_METHODS), 2, "forest")
    p.set_defaults(sub_parser=p)

    p = sub.add_parser("a1", help="the walking Unitree A1 through random rooms")
    p.add_argument("--runs", type=int, default=20, help="rooms (default: 20)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per run")
    _common(p, "sos", 2, "indoor_a1")
    p.set_defaults(sub_parser=p)

    p = sub.add_parser("track", help="follow a time-parametrized reference (CSV or .npy) in a world or on a map")
    p.add_argument("--trajectory", required=True, help="CSV with columns t,x,y,yaw, or .npy rows (x, y, yaw, t)")
    p.add_argument(
        "--interpolate",
        choices=("screw", "linear", "heading"),
        default="screw",
        help="between rows: screw (constant body twist: arcs; for dense samples), linear (straight legs, yaw "
        "interpolated), heading (straight legs facing the direction of travel) (default: screw)",
    )
    p.add_argument("--resample", type=float, default=None, metavar="M", help="insert samples every M metres")
    p.add_argument(
        "--speed", type=float, default=None, metavar="M/S", help="re-time the path at this speed (turns at 1 rad/s)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--world", choices=("forest", "lturn"), default=None, help="built-in world (default: forest)")
    where.add_argument(
        "--map",
        default=None,
        help="occupancy map: a ROS map_server .yaml, a .png/.pgm (dark = occupied) or .npy (nonzero = occupied)",
    )
    p.add_argument("--seed", type=int, default=0, help="world seed (built-in worlds)")
    p.add_argument("--resolution", type=float, default=None, help="map cell size, m (needed with an image or .npy)")
    p.add_argument("--origin", default=None, help="map lower-left corner x,y in m (default: 0,0; e.g. --origin -1.5,2)")
    p.add_argument("--negate", action="store_true", help="image: light pixels are occupied")
    p.add_argument("--robot", default="rectangle", help=ROBOT_HELP)
    p.add_argument("--robot-vertices", default=None, metavar="X,Y;X,Y;...", help="the robot as body-frame vertices, m")
    p.add_argument("--max-lag", type=float, default=0.3, help="m behind the reference before catch-up mode")
    p.add_argument("--no-check", action="store_true", help="run even when no route is found for this robot")
    p.add_argument(
        "--env-arg", action="append", default=[], metavar="KEY=VALUE", help="env option, repeatable (JSON value)"
    )
    p.add_argument("--out", default="results", help="report folder (default: results)")
    p.add_argument("--name", default="track", help="report file stem (default: track)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it shows only on a terminal)")
    p.set_defaults(sub_parser=p)

    p = sub.add_parser("stress", help="the fault matrix: every method under sensor, timing, actuation faults, movers")
    p.add_argument(
        "--scenarios",
        default="all",
        help="comma-separated scenario names (beam_dropout=0.6, combined, crowd, ...), groups (nominal, sensor, "
        "timing, actuation, combined, movers), a fault's name (both levels), faults, acceptance or all (default: all)",
    )
    p.add_argument("--seeds", default="0-9", help="a count (10), a range (0-9) or a list (0,3,7-9) (default: 0-9)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per run")
    p.add_argument("--list", action="store_true", help="list the scenarios and selections, run nothing")
    _common(p, ",".join(stress.DEFAULT_METHODS), 2, "stress", out="results/stress")
    p.set_defaults(sub_parser=p)

    p = sub.add_parser("forest3d", help="the SE(3) controller through 3D forests: tracking, a random policy, speed")
    p.add_argument("--runs", type=int, default=10, help="forests per body (default: 10)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--robots", default="box,ellipsoid", help="comma-separated bodies: box, ellipsoid (default: both)")
    p.add_argument(
        "--random-steps", type=int, default=2000, help="steps of the random policy behind the filter (0: skip)"
    )
    p.add_argument(
        "--planar-steps", type=int, default=600, help="planar forest steps for the solve-time comparison (0: skip)"
    )
    p.add_argument("--no-fault-runs", action="store_true", help="skip the tracking runs under sensor faults")
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per run")
    p.add_argument("--workers", type=int, default=2, help="parallel runs (default: 2)")
    p.add_argument(
        "--env-arg", action="append", default=[], metavar="KEY=VALUE", help="env option, repeatable (JSON value)"
    )
    p.add_argument("--out", default="results", help="report folder (default: results)")
    p.add_argument("--name", default="forest3d", help="report file stem (default: forest3d)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(sub_parser=p)

    sub.add_parser(
        "train",
        help="stable-baselines3 PPO/SAC with and without the filter (sos-nav train --help)",
        add_help=False,
        prefix_chars="\0",  # every argument goes on to sos_nav.train, --help included
    ).add_argument("args", nargs=argparse.REMAINDER)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = _plain_negative_values(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    if args.command == "train":
        from .train import main as train_main

        train_main(args.args, prog=f"{PROG} train")
        return 0
    try:
        return _run(args, argv)
    except CLIError as err:
        return _fail(args.sub_parser.prog, str(err))


def _run(args, argv: list[str]) -> int:
    if args.command == "track":
        return _track(args, argv)
    if args.command == "stress" and args.list:
        return _list_scenarios()
    if args.command == "forest3d":
        return _forest3d(args, argv)
    methods = _csv_list(args.methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise CLIError(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    if args.workers < 1:
        raise CLIError("--workers must be >= 1")
    common = {
        "methods": methods,
        "workers": args.workers,
        "backend": args.backend,
        "out": args.out,
        "name": args.name,
        "command": f"{PROG} " + " ".join(argv),
        # Shown on a terminal only (tqdm's rule for disable=None).
        "progress": False if args.no_progress else None,
    }
    try:
        common["env_kwargs"] = parse_env_args(args.env_arg)
    except ValueError as err:
        raise CLIError(str(err)) from None
    if args.command == "stress":
        return _stress(args, common)
    env_id = {"lturn": "SOSNav/LTurn-v0", "forest": "SOSNav/Forest-v0", "a1": "SOSNav/IndoorA1-v0"}[args.command]
    try:
        if args.command == "lturn":
            robots = _csv_list(args.robots)
            if not robots:
                raise CLIError("--robots is empty")
            for r in robots:
                _robot(r)
            check_env_args(common["env_kwargs"], [env_id])
            report = experiments.reproduce_lturn(robots, **common)
        elif args.command == "forest":
            if args.runs < 1:
                raise CLIError("--runs must be >= 1")
            robot, file_options = _robot(args.robot)
            common["env_kwargs"] = {**file_options, **common["env_kwargs"]}
            check_env_args(common["env_kwargs"], [env_id])
            report = experiments.reproduce_forest(
                args.runs,
                first_seed=args.first_seed,
                robot=robot,
                max_steps=args.max_steps,
                figure_seeds=args.figure_seeds,
                **common,
            )
        else:
            if args.runs < 1:
                raise CLIError("--runs must be >= 1")
            check_env_args(common["env_kwargs"], [env_id])
            report = experiments.reproduce_indoor(
                args.runs, first_seed=args.first_seed, max_steps=args.max_steps, **common
            )
    except (RuntimeError, ValueError) as err:  # e.g. the ray backend without ray installed
        raise CLIError(str(err)) from None
    body = report.text.split("\n## Every run")[0]
    print(body)
    print(f"report: {report.markdown} (and {report.csv.name}, {report.figure.name})")
    return 0


def _forest3d(args, argv: Sequence[str]) -> int:
    from .forest3d import ROBOTS, run_forest3d

    robots = _csv_list(args.robots)
    bad = [r for r in robots if r not in ROBOTS]
    if bad or not robots:
        raise CLIError(f"--robots: unknown or no bodies {bad}; choose from {', '.join(ROBOTS)}")
    for name in ("runs", "workers"):
        if getattr(args, name) < 1:
            raise CLIError(f"--{name} must be >= 1")
    if args.random_steps < 0 or args.planar_steps < 0:
        raise CLIError("--random-steps and --planar-steps must be >= 0")
    try:
        env_kwargs = parse_env_args(args.env_arg)
        if "robot" in env_kwargs:
            raise CLIError("--env-arg robot=...: choose the bodies with --robots")
        check_env_args(env_kwargs, ["SOSNav/Forest3D-v0"])
        md = run_forest3d(
            robots=robots,
            runs=args.runs,
            first_seed=args.first_seed,
            random_steps=args.random_steps,
            planar_steps=args.planar_steps,
            fault_runs=not args.no_fault_runs,
            env_kwargs=env_kwargs,
            max_steps=args.max_steps,
            workers=args.workers,
            out=args.out,
            name=args.name,
            command=f"{PROG} " + " ".join(argv),
            progress=False if args.no_progress else None,
        )
    except (RuntimeError, ValueError) as err:
        raise CLIError(str(err)) from None
    text = md.read_text()
    print(text.split("\n## Every run")[0])
    print(f"report: {md} (and {md.stem}.csv, {md.stem}.png)")
    return 0


def _list_scenarios() -> int:
    print(stress.scenario_table(stress.STRESS_MATRIX))
    print()
    print("selections (--scenarios also takes these):")
    for key, names in stress.SELECTIONS.items():
        print(f"  {key}: {','.join(names)}")
    return 0


def _stress(args, common: dict) -> int:
    if args.max_steps is not None and args.max_steps < 1:
        raise CLIError("--max-steps must be >= 1")
    try:
        scenarios = stress.parse_scenarios(args.scenarios)
        seeds = stress.parse_seeds(args.seeds)
        check_env_args(common["env_kwargs"], sorted({WORLDS[s.world] for s in scenarios}))
        # Every scenario's options and faults checked before the first run.
        stress.make_stress_jobs(common["methods"], scenarios, seeds, common["env_kwargs"], args.max_steps)
        report = stress.stress(scenarios, seeds=seeds, max_steps=args.max_steps, **common)
    except (RuntimeError, ValueError) as err:  # also the ray backend without ray installed
        raise CLIError(str(err)) from None
    print(report.text.split("\n![")[0])
    print(f"report: {report.markdown} (and {report.csv.name}, {report.runs_csv.name}, {report.figure.name})")
    return 0


def _origin(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise CLIError(f"--origin expects x,y in metres (e.g. --origin -1.5,2), got {text!r}") from None
    return x, y


def _track(args, argv: Sequence[str]) -> int:
    from envs.occupancy_map import OccupancyMap
    from sos_safety import InputError

    from .tracking import TrackingOptions, track, write_report
    from .trajectory import ReferenceTrajectory

    try:
        trajectory = ReferenceTrajectory.load(args.trajectory, interpolation=args.interpolate)
        if args.resample is not None or args.speed is not None:
            trajectory = trajectory.resampled(spacing=args.resample, speed=args.speed)
        robot, file_options = _robot(args.robot, args.robot_vertices)
        env_kwargs = {**file_options, **parse_env_args(args.env_arg)}
        occupancy_map, world = None, args.world or "forest"
        if args.map is not None:
            options = {"negate": True} if args.negate else {}
            occupancy_map = OccupancyMap.load(args.map, args.resolution, _origin(args.origin), **options)
            world = f"map {args.map}"
        elif args.resolution is not None or args.origin is not None:
            raise CLIError("--resolution and --origin describe a --map; the built-in worlds have their own")
        check_env_args(env_kwargs, ["SOSNav/Map-v0" if occupancy_map is not None else WORLDS[world]])
        result = track(
            trajectory,
            world,
            None if occupancy_map is not None else args.seed,
            occupancy_map=occupancy_map,
            robot=robot,
            env_kwargs=env_kwargs,
            options=TrackingOptions(max_lag=args.max_lag, resume_lag=min(0.1, args.max_lag)),
            progress=False if args.no_progress else None,
            check=not args.no_check,
        )
    except (InputError, ValueError) as err:
        raise CLIError(str(err)) from None
    report = write_report(result, args.out, args.name, f"{PROG} " + " ".join(argv))
    m = result.metrics
    print(report.text.split("\n![")[0])
    print(
        f"summary: RMS position error {m['rms_position_error']:.3f} m, {m['collisions']} collisions, "
        f"{m['interventions']} interventions, reached the end: {'yes' if m['reached_end'] else 'no'}"
    )
    print(f"report: {report.markdown} (and {report.csv.name}, {report.figure.name})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
