"""Benchmark the environments: free-region extraction per scan and env steps per second.

    python scripts/bench_envs.py --scans 500 --steps 3000

Prints Markdown tables and writes them to ``<out>/bench_envs.md``. All rows come from one run,
so they are comparable with each other; machines are shared and noisy, compare runs with care.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs  # noqa: F401
from agents import SOSTrackerAgent
from envs.polyline import Polyline
from envs.robots import densify
from sos_safety import Pose2D

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table, publish  # noqa: E402


def _free_poses(env, rng, n, lateral):
    """Random poses within ``lateral`` metres of the world's path, heading along it +-0.5 rad,
    whose footprint keeps 3 cm from every obstacle (checked on the densified outline)."""
    u = env.unwrapped
    path = Polyline(u.world.path)
    edge = densify(u._footprint, 20)
    outline = np.concatenate([scale * edge for scale in (1.0, 0.66, 0.33, 0.0)])  # and the inside
    poses = []
    while len(poses) < n:
        point, heading = path.point_at(rng.uniform(0, path.length))
        normal = np.array([-np.sin(heading), np.cos(heading)])
        x, y = point + rng.uniform(-lateral, lateral) * normal
        pose = Pose2D(x, y, heading + rng.uniform(-0.5, 0.5))
        if u.world.map.distance(pose.transform(outline)).min() > 0.03:
            poses.append(pose)
    return poses


def bench_free_region(env_id: str, n_scans: int, seed: int, lateral: float, **kwargs) -> dict:
    """Time ``FreeRegionExtractor.extract`` on lidar scans from random free poses of one world."""
    env = gym.make(env_id, **kwargs)
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        rng = np.random.default_rng(seed)
        scans = [(u._lidar.scan(p), rng.uniform(-2, 2, 2)) for p in _free_poses(env, rng, n_scans, lateral)]
        u._extractor.extract(scans[0][0].points, scans[0][1], scans[0][0].hit_ranges)  # warm up
        times, faces, ok = [], [], 0
        for scan, target in tqdm(scans, desc=f"free region {env_id}", leave=False):
            t0 = time.perf_counter()
            result = u._extractor.extract(scan.points, target, scan.hit_ranges)
            times.append(time.perf_counter() - t0)
            faces.append(result.region.n_faces)
            ok += result.status == "ok"
        t = 1e3 * np.asarray(times)
        hits = np.array([len(s.points) for s, _ in scans])
        return {
            "world": env_id,
            "scans": len(scans),
            "hits per scan": f"{hits.mean():.0f} (max {hits.max()})",
            "faces": f"{np.mean(faces):.1f}",
            "median ms": f"{np.median(t):.3f}",
            "p90 ms": f"{np.percentile(t, 90):.3f}",
            "p99 ms": f"{np.percentile(t, 99):.3f}",
            "status ok": f"{ok}/{len(scans)}",
        }
    finally:
        env.close()


def bench_steps(env_id: str, n_steps: int, seed: int, controller: bool, **kwargs) -> dict:
    """Env steps per second, with the SOS tracker choosing actions or with a scripted forward drive."""
    env = gym.make(env_id, **kwargs)
    try:
        obs, info = env.reset(seed=seed)
        agent = SOSTrackerAgent.for_env(env) if controller else None
        stages = {k: 0.0 for k in info["timings"]}
        solve = 0.0
        t0 = time.perf_counter()
        for _ in tqdm(range(n_steps), desc=f"steps {env_id}", leave=False):
            if agent is not None:
                action, sol = agent.predict(obs, info)
                solve += sol.solve_time
            else:  # drive forward, stop short of obstacles: the env's own cost, no controller
                action = np.array([0.4, 0.0, 0.1]) if info["clearance"] > 0.15 else np.array([0.0, 0.0, 0.5])
            obs, _, term, trunc, info = env.step(action)
            for k, v in info["timings"].items():
                stages[k] += v
            if term or trunc:
                obs, info = env.reset(seed=seed)
        wall = time.perf_counter() - t0
        row = {
            "world": env_id,
            "actions": "SOS tracker" if controller else "scripted (no controller)",
            "steps/s": f"{n_steps / wall:.0f}",
            "ms/step": f"{1e3 * wall / n_steps:.3f}",
        }
        row.update({f"{k} ms": f"{1e3 * v / n_steps:.3f}" for k, v in stages.items()})
        row["controller ms"] = f"{1e3 * solve / n_steps:.3f}" if controller else "-"
        return row
    finally:
        env.close()


def _scripted(clearance: np.ndarray) -> np.ndarray:
    """bench_steps' scripted drive for a batch of worlds: forward, turn on the spot near obstacles."""
    return np.where((np.asarray(clearance) > 0.15)[:, None], [0.4, 0.0, 0.1], [0.0, 0.0, 0.5])


def _time_single(env, state, n_steps: int) -> tuple[float, dict]:
    obs, info = state["last"]
    stages = dict.fromkeys(info["timings"], 0.0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, term, trunc, info = env.step(_scripted([info["clearance"]])[0])
        for k, v in info["timings"].items():
            stages[k] += v
        if term or trunc:
            obs, info = env.reset()
    state["last"] = (obs, info)
    return time.perf_counter() - t0, stages


def _time_vector(vec, state, n_steps: int) -> tuple[float, dict]:
    obs, info = state["last"]
    stages = dict.fromkeys(("lidar", "planning", "free_region", "collision"), 0.0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, _, _, info = vec.step(_scripted(info["clearance"]))  # autoreset: NEXT_STEP
        for timing in info["timings"]:
            for k in stages:
                stages[k] += timing[k]
    state["last"] = (obs, info)
    return time.perf_counter() - t0, stages


def bench_vector(
    env_id: str, num_envs: int, vector_steps: int, single_steps: int, blocks: int, seed: int, workers: int = 1
) -> list:
    """Aggregate steps/s of the vector env (``num_envs`` worlds) against the single PyBullet env
    (and the single closed-form one), in alternating blocks of one process run; medians of the
    blocks. The stage columns are per world-step, from ``info["timings"]`` (the vector env's
    batched lidar cast, clearance and obstacle-memory fusion and query are in the ``rest`` column).
    ``workers > 1`` adds the vector env stepping its worlds in that many processes (``workers=``),
    whose stage columns are the processes' time per world-step, spent side by side."""
    kinds = {
        "single, PyBullet": gym.make(env_id),
        "single, analytic": gym.make(env_id, physics="analytic"),
        f"vector N={num_envs}, analytic": gym.make_vec(
            env_id, num_envs=num_envs, vectorization_mode="vector_entry_point"
        ),
    }
    if workers > 1:  # the same worlds over this process and workers - 1 others (one per core)
        kinds[f"vector N={num_envs}, analytic, {workers} processes"] = gym.make_vec(
            env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", workers=workers
        )
    try:
        states = {name: {"last": env.reset(seed=seed)} for name, env in kinds.items()}
        rates: dict[str, list[float]] = {name: [] for name in kinds}
        stage_sums: dict[str, dict] = {name: {} for name in kinds}
        for _ in tqdm(range(blocks), desc=f"vector {env_id}", leave=False):
            for name, env in kinds.items():
                vector = name.startswith("vector")
                n = vector_steps if vector else single_steps
                wall, stages = (_time_vector if vector else _time_single)(env, states[name], n)
                world_steps = n * (num_envs if vector else 1)
                rates[name].append(world_steps / wall)
                for k, v in stages.items():
                    stage_sums[name][k] = stage_sums[name].get(k, 0.0) + v / world_steps / blocks
                stage_sums[name]["wall"] = stage_sums[name].get("wall", 0.0) + wall / world_steps / blocks
        base = float(np.median(rates["single, PyBullet"]))
        rows = []
        for name in kinds:
            rate = float(np.median(rates[name]))
            st = stage_sums[name]
            accounted = sum(v for k, v in st.items() if k != "wall")
            rows.append(
                {
                    "env": name,
                    "steps/s (aggregate)": f"{rate:.0f}",
                    "x single PyBullet": f"{rate / base:.2f}",
                    "ms per world-step": f"{1e3 / rate:.3f}",
                    **{f"{k} ms": f"{1e3 * v:.3f}" for k, v in st.items() if k != "wall"},
                    # Several processes: the stages ran side by side, their sum is not wall time.
                    "rest ms": "-" if name.endswith("processes") else f"{1e3 * (st['wall'] - accounted):.3f}",
                }
            )
        return rows
    finally:
        for env in kinds.values():
            env.close()


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scans", type=int, default=500)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--vector-steps", type=int, default=100, help="vector steps per block (x num-envs worlds)")
    parser.add_argument("--blocks", type=int, default=3)
    parser.add_argument("--only-vector", action="store_true", help="run the vector section alone")
    args = parser.parse_args(argv)

    vector_rows = bench_vector(
        "SOSNav/Forest-v0", args.num_envs, args.vector_steps, args.num_envs * args.vector_steps // 4, args.blocks,
        args.seed,
    )  # fmt: skip
    vector_section = [
        f"## Vector env: `gym.make_vec('SOSNav/Forest-v0', num_envs={args.num_envs}, "
        "vectorization_mode='vector_entry_point')`, scripted actions",
        "",
        f"Alternating blocks ({args.blocks}) of {args.vector_steps} vector steps and "
        f"{args.num_envs * args.vector_steps // 4} single steps in one run; medians. `lidar` includes the obstacle "
        "memory (fusion and query); `rest` is everything else (for the vector env: its batched lidar cast, "
        "clearance, obstacle-memory fusion and query, which run before the per-world timings start, the info "
        "batching, reward and observation assembly).",
        "",
        markdown_table(vector_rows),
        "",
    ]
    if args.only_vector:
        report = "\n".join(["# Environment benchmarks (vector section)", "", *vector_section])
        publish(args.out, "bench_envs_vector.md", report)
        return report
    region_rows = [
        bench_free_region("SOSNav/Forest-v0", args.scans, args.seed, lateral=3.5),
        # A corridor: nearly every one of the 360 beams returns a point.
        bench_free_region("SOSNav/LTurn-v0", args.scans, args.seed, lateral=0.15),
    ]
    step_rows = [
        bench_steps("SOSNav/Forest-v0", args.steps, args.seed, controller=False),
        bench_steps("SOSNav/Forest-v0", args.steps, args.seed, controller=True),
        bench_steps("SOSNav/LTurn-v0", args.steps, args.seed, controller=False),
    ]
    cpu = platform.processor() or platform.machine()
    machine = f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"
    report = "\n".join(
        [
            "# Environment benchmarks",
            "",
            f"Machine: {machine}. Command: `python scripts/bench_envs.py --scans {args.scans} --steps {args.steps}`.",
            "",
            "## Free-region extraction (360-beam scans from random free poses along each world's path)",
            "",
            markdown_table(region_rows),
            "",
            "## Environment step throughput (lidar + local planning + free region + collision query)",
            "",
            markdown_table(step_rows),
            "",
            *vector_section,
        ]
    )
    publish(args.out, "bench_envs.md", report)
    return report


if __name__ == "__main__":
    main()
