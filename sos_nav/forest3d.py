"""``sos-nav forest3d``: the SE(3) controller through 3D forests, with its report.

Three parts, in one run:

* **tracking**: :class:`agents.SOSTrackerAgent` on ``SOSNav/Forest3D-v0`` for each body and
  forest seed: success (goal reached with no contact), contacts of the true body on the whole
  motion, RMS distance to the planned route, ``eta`` (driven length over the straight
  start-goal distance), the smallest clearance, whether every command was certified (the
  controller's independent check), and the largest roll while crossing the gate (whose slot is
  narrower than the body's width);
* **random policy behind the filter**: uniformly random twists through
  :class:`sos_safety.SafetyFilter` for a fixed number of steps (episodes restart on their own):
  contact onsets and uncertified motions;
* **speed**: lidar, free region, solve and whole-step wall times (median, p99), and the planar
  forest's solve times (``SOSNav/Forest-v0`` with the same agent) beside them.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .reports import markdown_table, write_csv

logger = logging.getLogger(__name__)

ROBOTS = ("box", "ellipsoid")
ENV_ID = "SOSNav/Forest3D-v0"
#: Random policies: uniform over the action box, or with the forward speed drawn in
#: ``[0.3, 1] v_max`` (so that the body keeps running into the forest and the filter must act).
POLICIES = ("uniform", "forward")

#: The sensor faults of the "faults" tracking runs: half the beams lost, one scan in five lost,
#: 1 cm of range noise on top of the lidar's and 20 ghost returns a scan.
FAULT_RUN = {"beam_dropout": 0.5, "scan_blackout": 0.2, "range_noise": 0.01, "spurious_returns": 20.0}
#: The gate's slot in the fault runs. The declared noise makes the region keep 3 cm more from
#: every return and the remembered returns 1.7 cm more again, so the 0.4 m slot leaves the
#: rolled 0.15 m body about 2 cm a side, too little to be certified through; 0.45 m is still
#: narrower than the body's 0.5 m width (it must roll).
FAULT_GATE_WIDTH = 0.45

#: One tracker per body and env settings per worker process, kept across its runs as on a robot
#: that runs for hours: each relaxation's program is compiled once (20-600 ms) on first use.
_AGENTS: dict[str, object] = {}


@dataclass
class Run3D:
    """One tracking or random-policy episode set and what was measured."""

    kind: str  # "track", "track (faults)", "random (uniform)" or "random (forward)"
    robot: str
    seed: int
    steps: int = 0
    success: bool = False
    collisions: int = 0
    uncertified: int = 0
    sim_time: float = 0.0
    rms_route_error: float = float("nan")
    eta: float = float("nan")
    min_clearance: float = float("inf")
    gate_roll_deg: float = float("nan")
    gate_gap: float = float("nan")
    statuses: Counter = field(default_factory=Counter)
    region_statuses: Counter = field(default_factory=Counter)
    times: dict = field(default_factory=dict)  # stage -> list of seconds
    poses: list = field(default_factory=list)  # (position (3,), rotation (3, 3)) per step
    episodes: int = 0


def route_distance(points: np.ndarray, route: np.ndarray) -> np.ndarray:
    """Distance from each point ``(N, 3)`` to the polyline ``route`` ``(K, 3)``."""
    a, b = route[:-1], route[1:]
    ab = b - a
    t = np.einsum("nkj,kj->nk", points[:, None, :] - a[None], ab) / np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-18)
    q = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - q, axis=2).min(axis=1)


def roll_deg(R: np.ndarray) -> float:
    """The body's tilt of its y axis out of the horizontal plane, degrees (0 level, 90 on edge)."""
    return float(np.degrees(np.arcsin(np.clip(abs(R[2, 1]), 0.0, 1.0))))


def _track(robot: str, seed: int, env_kwargs: dict, max_steps: int | None, kind: str = "track") -> Run3D:
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from agents import SOSTrackerAgent

    env = gym.make(ENV_ID, robot=robot, **env_kwargs)
    if max_steps is not None:
        env = gym.wrappers.TimeLimit(env.unwrapped, max_steps)
    run = Run3D(kind, robot, seed, times={k: [] for k in ("lidar", "free_region", "solve", "step", "collision")})
    try:
        key = repr((robot, sorted(env_kwargs.items())))
        agent = _AGENTS.get(key)
        if agent is None:
            agent = _AGENTS[key] = SOSTrackerAgent.for_env(env)
        obs, info = env.reset(seed=seed)
        u = env.unwrapped
        gate = u.world.gate
        gate_x = gate.x if gate is not None else None
        run.gate_gap = gate.width if gate is not None else float("nan")
        positions = [info["pose"].translation]
        gate_roll, prev_x = 0.0, info["pose"].translation[0]
        clear = [info["clearance"]]
        while True:
            t0 = time.perf_counter()
            action, sol = agent.predict(obs, info)
            t1 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            t2 = time.perf_counter()
            run.steps += 1
            run.statuses[sol.status] += 1
            run.uncertified += int(not sol.certified and bool(np.any(action)))  # a stop is not a motion
            run.region_statuses[info["free_region_status"]] += 1
            run.times["solve"].append(t1 - t0)
            run.times["step"].append(t2 - t0)
            for stage in ("lidar", "free_region", "collision"):
                run.times[stage].append(info["timings"][stage])
            pose = info["pose"]
            positions.append(pose.translation)
            run.poses.append((pose.translation.copy(), pose.rotation.copy()))
            clear.append(info["clearance"])
            x = pose.translation[0]
            if gate_x is not None and min(prev_x, x) - 0.3 <= gate_x <= max(prev_x, x) + 0.3:
                gate_roll = max(gate_roll, roll_deg(pose.rotation))
            prev_x = x
            if terminated or truncated:
                break
        P = np.array(positions)
        run.collisions = int(info["collisions"])
        run.success = bool(info["is_success"]) and run.collisions == 0
        run.sim_time = run.steps * u.control_dt
        run.rms_route_error = float(np.sqrt(np.mean(route_distance(P, u.world.route.points) ** 2)))
        straight = float(np.linalg.norm(u.world.goal.translation - u.world.start.translation))
        run.eta = float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum() / straight)
        run.min_clearance = float(min(clear))
        run.gate_roll_deg = gate_roll if gate_x is not None else float("nan")
        run.episodes = 1
        run.world = u.world  # for the figure (not pickled into the CSV)
    finally:
        env.close()
    return run


def _random(robot: str, seed: int, env_kwargs: dict, steps: int, policy: str = "uniform") -> Run3D:
    import gymnasium as gym

    import envs  # noqa: F401
    from sos_safety import SafetyFilter

    env = SafetyFilter(gym.make(ENV_ID, robot=robot, **env_kwargs))
    run = Run3D(f"random ({policy})", robot, seed, times={"solve": [], "step": []})
    rng = np.random.default_rng(seed)
    try:
        high = env.action_space.high.astype(float)
        low = -high.copy()
        if policy == "forward":
            low[3] = 0.3 * high[3]
        _, info = env.reset(seed=seed)
        run.episodes = 1
        total = 0
        clear = []
        for _ in range(steps):
            t0 = time.perf_counter()
            _, _, terminated, truncated, info = env.step(rng.uniform(low, high))
            run.times["step"].append(time.perf_counter() - t0)
            run.times["solve"].append(info["solve_time"])
            run.steps += 1
            run.statuses[info["filter_status"]] += 1
            run.uncertified += int(not info["certified"] and bool(np.any(info["filtered_action"])))
            total += int(info["collision"])
            clear.append(info["clearance"])
            if terminated or truncated:
                _, info = env.reset()
                run.episodes += 1
        run.collisions = total
        run.min_clearance = float(min(clear))
        run.sim_time = run.steps * env.unwrapped.control_dt
    finally:
        env.close()
    return run


def _planar_solve_times(steps: int) -> list[float]:
    """The SOS tracker's solve times on the planar forest (seed 0), for the side-by-side table."""
    import gymnasium as gym

    import envs  # noqa: F401
    from agents import SOSTrackerAgent

    env = gym.make("SOSNav/Forest-v0")
    try:
        agent = SOSTrackerAgent.for_env(env)
        obs, info = env.reset(seed=0)
        times = []
        for _ in range(steps):
            action, sol = agent.predict(obs, info)
            times.append(sol.solve_time)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    finally:
        env.close()
    return times


def _lidar_backends(seed: int, n_poses: int = 60) -> dict:
    """Both lidar backends on the same poses along the route of forest ``seed``: their scan times
    and how far apart their ranges are where both return (PyBullet's ray cast stops up to ~1 mm
    outside a surface, more on grazing rays)."""
    import gymnasium as gym

    import envs  # noqa: F401
    from envs.lidar3d import Lidar3D
    from sos_safety import Pose3D

    env = gym.make(ENV_ID)
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        lidars = {
            b: Lidar3D(
                u.lidar.n_elevation, u.lidar.n_azimuth, u.lidar.elevation_deg, u.lidar_range, noise=0.0, backend=b
            )
            for b in ("analytic", "bullet")
        }
        route = u.world.route
        times: dict[str, list[float]] = {b: [] for b in lidars}
        diffs = []
        for s in np.linspace(0.0, route.length, n_poses):
            pose = Pose3D(route.position(s))
            scans = {}
            for b, lidar in lidars.items():
                t0 = time.perf_counter()
                scans[b] = lidar.scan(u._scene, pose)
                times[b].append(time.perf_counter() - t0)
            both = scans["analytic"].hit & scans["bullet"].hit
            diffs.append(np.abs(scans["analytic"].ranges[both] - scans["bullet"].ranges[both]))
        d = np.concatenate(diffs)
        return {
            "times": times,
            "rays": int(sum(len(x) for x in diffs)),
            "median_diff": float(np.median(d)),
            "within_1mm": float(np.mean(d <= 1e-3)),
            "max_diff": float(d.max()),
        }
    finally:
        env.close()


def _job(job: tuple) -> Run3D:
    kind, robot, seed, env_kwargs, extra = job
    if kind.startswith("track"):
        return _track(robot, seed, env_kwargs, extra, kind)
    if kind in POLICIES:
        return _random(robot, seed, env_kwargs, extra, kind)
    raise ValueError(f"unknown job kind {kind!r}")


def _ms(values: Sequence[float]) -> str:
    if not len(values):
        return "-"
    v = np.asarray(values) * 1e3
    return f"{np.median(v):.1f} / {np.percentile(v, 99):.1f}"


def run_forest3d(
    *,
    robots: Sequence[str] = ROBOTS,
    runs: int = 10,
    first_seed: int = 0,
    random_steps: int = 2000,
    planar_steps: int = 600,
    lidar_poses: int = 60,
    fault_runs: bool = True,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    workers: int = 2,
    out: str | Path = "results",
    name: str = "forest3d",
    command: str = "sos-nav forest3d",
    progress: bool | None = None,
) -> Path:
    """Run the three parts (module docstring) and write ``out/name.md``, ``.csv`` and ``.png``."""
    from .experiments import machine

    env_kwargs = dict(env_kwargs or {})
    jobs = [("track", r, first_seed + k, env_kwargs, max_steps) for r in robots for k in range(runs)]
    if fault_runs:
        options = {"gate_width": FAULT_GATE_WIDTH, **env_kwargs.get("world_options", {})}
        faulty = {**env_kwargs, "faults": FAULT_RUN, "world_options": options}
        jobs += [("track (faults)", r, first_seed + k, faulty, max_steps) for r in robots for k in range(runs)]
    jobs += [(p, r, first_seed, env_kwargs, random_steps) for p in POLICIES for r in robots if random_steps > 0]
    t0 = time.perf_counter()
    results: list[Run3D] = []
    bar = tqdm(total=len(jobs), desc="forest3d", disable=None if progress is None else not progress)
    if workers == 1:
        for job in jobs:
            results.append(_job(job))
            bar.update()
    else:  # spawned workers: PyBullet and numba's threads do not survive a fork
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for run in pool.map(_job, jobs):
                results.append(run)
                bar.update()
    bar.close()
    planar = _planar_solve_times(planar_steps) if planar_steps > 0 else []
    backends = _lidar_backends(first_seed) if lidar_poses > 0 else None
    wall = time.perf_counter() - t0
    return write_report(results, planar, backends, wall, out, name, command, machine())


def write_report(results, planar, backends, wall, out, name, command, machine_line) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tracks = [r for r in results if r.kind.startswith("track")]
    randoms = [r for r in results if r.kind.startswith("random")]
    summary, speed = [], []
    for kind, robot in dict.fromkeys((r.kind, r.robot) for r in tracks):
        rs = [r for r in tracks if r.robot == robot and r.kind == kind]
        ok = [r for r in rs if r.success]
        statuses = sum((r.statuses for r in rs), Counter())
        steps = sum(r.steps for r in rs)
        summary.append(
            {
                "body": robot,
                "sensor faults": "yes" if kind == "track (faults)" else "-",
                "runs": len(rs),
                "success": f"{len(ok)}/{len(rs)}",
                "contacts (true body, whole motion)": sum(r.collisions for r in rs),
                "uncertified motions": f"{sum(r.uncertified for r in rs)} of {steps}",
                "RMS route error (m)": f"{np.mean([r.rms_route_error for r in rs]):.3f}",
                "eta": f"{np.mean([r.eta for r in rs]):.3f}",
                "min clearance (m)": f"{min(r.min_clearance for r in rs):.3f}",
                "traversing time (s)": f"{np.mean([r.sim_time for r in ok]):.1f}" if ok else "-",
                "gate roll (deg, min over runs)": f"{np.nanmin([r.gate_roll_deg for r in rs]):.0f}",
                "statuses": ", ".join(f"{k} {v}" for k, v in statuses.most_common()),
            }
        )
        if kind != "track":
            continue
        times = {k: [t for r in rs for t in r.times[k]] for k in rs[0].times}
        speed.append(
            {
                "world": f"Forest3D, {robot}",
                "lidar (ms)": _ms(times["lidar"]),
                "free region (ms)": _ms(times["free_region"]),
                "contact check (ms)": _ms(times["collision"]),
                "solve (ms)": _ms(times["solve"]),
                "whole step (ms)": _ms(times["step"]),
                "steps/s (median)": f"{1.0 / np.median(times['step']):.0f}",
                "steps within 100 ms": f"{np.mean(np.asarray(times['step']) <= 0.1):.1%}",
            }
        )
    if planar:
        speed.append(
            {
                "world": "planar Forest-v0, rectangle",
                "lidar (ms)": "-",
                "free region (ms)": "-",
                "contact check (ms)": "-",
                "solve (ms)": _ms(planar),
                "whole step (ms)": "-",
                "steps/s (median)": "-",
                "steps within 100 ms": "-",
            }
        )
    lidar_rows = []
    if backends is not None:
        for b, t in backends["times"].items():
            lidar_rows.append(
                {
                    "lidar backend": "closed form (default)" if b == "analytic" else "PyBullet rayTestBatch",
                    "scan (ms, median / p99)": _ms(t),
                }
            )
    random_rows = [
        {
            "policy": r.kind.removeprefix("random ").strip("()"),
            "body": r.robot,
            "steps": r.steps,
            "episodes": r.episodes,
            "contact onsets": r.collisions,
            "uncertified motions": r.uncertified,
            "min clearance (m)": f"{r.min_clearance:.3f}",
            "filter statuses": ", ".join(f"{k} {v}" for k, v in r.statuses.most_common()),
            "filter time (ms, median / p99)": _ms(r.times["solve"]),
        }
        for r in randoms
    ]
    per_run = [
        {
            "kind": r.kind,
            "body": r.robot,
            "seed": r.seed,
            "success": r.success,
            "steps": r.steps,
            "contacts": r.collisions,
            "uncertified": r.uncertified,
            "rms_route_error_m": round(r.rms_route_error, 4),
            "eta": round(r.eta, 4),
            "min_clearance_m": round(r.min_clearance, 4),
            "gate_gap_m": round(r.gate_gap, 3),
            "gate_roll_deg": round(r.gate_roll_deg, 1),
            "sim_time_s": round(r.sim_time, 2),
            "solve_ms_median": round(float(np.median(r.times["solve"])) * 1e3, 2),
            "region_statuses": " ".join(f"{k}:{v}" for k, v in r.region_statuses.items()),
        }
        for r in results
    ]
    write_csv(out / f"{name}.csv", per_run)
    figure = out / f"{name}.png"
    _figure([r for r in tracks if r.kind == "track" and hasattr(r, "world")], figure)
    text = "\n".join(
        [
            "# Forest3D: the SE(3) controller through 3D forests",
            "",
            f"`{command}`",
            "",
            f"{len(results)} jobs in {wall:.0f} s on {machine_line}, {time.strftime('%Y-%m-%d')}.",
            "",
            "## Tracking (SOSTrackerAgent)",
            "",
            markdown_table(summary) if summary else "(no runs)",
            "",
            "Success: the goal reached with no contact. Contacts: onsets of contact of the true body (the box, or a "
            "hull containing the ellipsoid) on the whole motion of every step (conservative advancement, 1 mm). "
            "Gate roll: the largest tilt of the body's y axis out of the horizontal within 0.3 m of the gate row, "
            "whose open slot (gate gap in the CSV) is narrower than the body's 0.5 m width. Sensor faults: "
            + ", ".join(f"{k} {v:g}" for k, v in FAULT_RUN.items())
            + f", the gate's slot {FAULT_GATE_WIDTH:g} m (the region then comes from this scan and the returns of "
            "the last 0.5 s, and keeps 3 cm more from every return for the declared noise; a lost first scan "
            "stops the body). Uncertified motions: moving commands the controller's independent check did not "
            "pass (a stop without a valid region, the documented answer to a lost first scan, is not one).",
            "",
            "## Random policy behind the SafetyFilter",
            "",
            "Uniform: twists drawn uniformly over the action box (the body mostly jitters near the start). Forward: "
            "the same with the forward speed drawn in [0.3, 1] v_max, so that the body keeps running into the forest "
            "and the filter has to correct. Episodes restart on their own (goal or time limit).",
            "",
            markdown_table(random_rows) if random_rows else "(not run)",
            "",
            "## Speed (median / p99)",
            "",
            markdown_table(speed) if speed else "(no runs)",
            "",
            "Whole step: the controller's solve and `env.step` (the motion, the contact check, the lidar, the route "
            "reference and the free region). The planar row is the same agent on `SOSNav/Forest-v0` (seed 0) in the "
            "same run. Each worker process keeps one tracker per body across its runs, so each shape of the "
            "relaxation (number of faces and vertex certificates kept, two stages) is compiled once, on its first use "
            "(20-600 ms): those first uses are the slow tail.",
            "",
            "### The lidar's two backends",
            "",
            markdown_table(lidar_rows) if lidar_rows else "(not run)",
            "",
            (
                f"The same {backends['rays']} returns (the default pattern, {len(backends['times']['analytic'])} poses "
                f"along the route of forest seed {min(r.seed for r in results)}): the ranges differ by "
                f"{backends['median_diff'] * 1e3:.3f} mm at the median, {backends['within_1mm']:.1%} of them within "
                f"1 mm, {backends['max_diff'] * 1e3:.1f} mm at most (grazing rays: PyBullet's cast stops up to about "
                "1 mm outside a surface and can report a ray that passes within 1 mm)."
            )
            if backends
            else "",
            "",
            f"![projections]({figure.name})",
            "",
            "## Every run",
            "",
            markdown_table(per_run),
            "",
        ]
    )
    md = out / f"{name}.md"
    md.write_text(text)
    return md


def _figure(tracks: list[Run3D], path: Path, shown: int = 2) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs.forest3d import make_robot_3d
    from envs.rendering3d import draw_projections
    from sos_safety import Pose3D

    by_seed: dict[int, list[Run3D]] = {}
    for r in tracks:
        by_seed.setdefault(r.seed, []).append(r)
    seeds = sorted(by_seed)[:shown]
    if not seeds:
        return
    size = by_seed[seeds[0]][0].world.map.size
    fig, axes = plt.subplots(2 * len(seeds), 1, figsize=(14, len(seeds) * 14 * (size[1] + size[2]) / size[0] + 1))
    axes = np.atleast_1d(axes)
    colors = ("tab:red", "tab:blue", "tab:purple", "tab:orange")
    for k, seed in enumerate(seeds):
        pair = (axes[2 * k], axes[2 * k + 1])
        for j, r in enumerate(by_seed[seed]):
            poses = [Pose3D(p, R) for p, R in r.poses]
            traj = np.array([p for p, _ in r.poses])
            draw_projections(
                pair,
                r.world.map if j == 0 else _empty(r.world.map),
                make_robot_3d(r.robot),
                poses,
                trajectory=traj,
                route=r.world.route.points if j == 0 else None,
                body_every=25,
                color=colors[j % len(colors)],
                label=r.robot,
            )
        pair[0].set_title(f"forest seed {seed}: top (x-y) and side (x-z); body drawn every 25 steps", fontsize=9)
        pair[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _empty(world_map):
    """The same bounds without obstacles (draw a second body's path without drawing the forest twice)."""
    from envs.world_map3d import WorldMap3D

    return WorldMap3D(world_map.bounds)
