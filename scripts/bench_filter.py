"""Safety-filter benchmark: what the filter adds to the bare controller's per-step solve time.

The SOS tracker drives the forest; at every step the recorded state (free region, local
reference) is solved by the bare controller (``SafeTwistController.solve``, what the tracker pays)
and, in the same loop so that machine noise hits both alike, filtered by
:class:`sos_safety.ActionCertifier` for several proposals:

* ``tracker``: the tracker's own certified twist (the filter certifies it and lets it pass);
* ``into nearest face``: full speed along the normal of the nearest face of the free region;
* ``random``: uniform in the action box;
* ``project always``: the random proposal with ``pass_through=False`` (every step solves).

Usage: python scripts/bench_filter.py [--steps 1500] [--seeds 2] [--out results]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs  # noqa: F401  (registers the ids)
from agents import SOSTrackerAgent
from sos_safety import ActionCertifier, SafeTwistController

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_solver import machine  # noqa: E402
from report_utils import markdown_table, publish  # noqa: E402

PROPOSALS = ("tracker", "into nearest face", "random", "project always")


def collect_states(n_steps: int, seeds: int, robot: str) -> tuple[list[tuple], object]:
    """(region, reference, tracker twist) along tracker runs in the default forest, and the
    tracker's controller config."""
    states, config = [], None
    per_seed = max(1, n_steps // seeds)
    for seed in range(seeds):
        env = gym.make("SOSNav/Forest-v0", robot=robot)
        agent = SOSTrackerAgent.for_env(env)
        config = agent.controller.config
        _, info = env.reset(seed=seed)
        for _ in range(per_seed):
            action, _ = agent.predict(None, info)
            states.append((info["free_region"], info["reference"], action.astype(float)))
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        env.close()
    return states, config


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def bench(n_steps: int, seeds: int, robot: str, seed: int) -> tuple[list[dict], dict]:
    states, config = collect_states(n_steps, seeds, robot)
    env = gym.make("SOSNav/Forest-v0", robot=robot)
    robot_shape, low, high = env.unwrapped.robot, env.action_space.low, env.action_space.high
    env.close()
    bare = SafeTwistController(robot_shape, config)
    filt = ActionCertifier(robot_shape, config, low=low, high=high)
    always = ActionCertifier(robot_shape, config, pass_through=False, low=low, high=high)
    rng = np.random.default_rng(seed)
    times = {"bare controller": []} | {p: [] for p in PROPOSALS}
    active = {p: [] for p in PROPOSALS}
    for region, reference, tracker_twist in tqdm(states, desc="filter benchmark", unit="step"):
        nearest = int(np.argmin(region.b))  # unit rows: b_i is the distance to face i
        toward = np.array([*(0.5 * region.A[nearest]), 0.0])
        random_twist = rng.uniform(low, high)
        times["bare controller"].append(_timed(bare.solve, reference, region))
        for name, certifier, proposal in (
            ("tracker", filt, tracker_twist),
            ("into nearest face", filt, toward),
            ("random", filt, random_twist),
            ("project always", always, random_twist),
        ):
            result = certifier(region, proposal)
            times[name].append(result.solve_time)
            active[name].append(result.active)
    base = np.median(times["bare controller"])
    rows = []
    for name, t in times.items():
        t = 1e3 * np.asarray(t)
        projected = np.asarray(active.get(name, []), dtype=bool)
        rows.append(
            {
                "case": name,
                "projected %": "-" if name == "bare controller" else f"{100.0 * projected.mean():.1f}",
                "median ms, projected steps": f"{np.median(t[projected]):.3f}" if projected.any() else "-",
                "median ms": f"{np.median(t):.3f}",
                "avg ms": f"{t.mean():.3f}",
                "p95 ms": f"{np.percentile(t, 95):.3f}",
                "max ms": f"{t.max():.3f}",
                "median vs bare": f"{np.median(t) / (1e3 * base):.2f}x",
                "projected vs bare": f"{np.median(t[projected]) / (1e3 * base):.2f}x" if projected.any() else "-",
            }
        )
    return rows, {"steps": len(states), "robot": robot}


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1500, help="recorded forest states")
    parser.add_argument("--seeds", type=int, default=2, help="forest seeds the states come from")
    parser.add_argument("--robot", default="rectangle")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random proposals")
    parser.add_argument("--out", default="results")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.seeds < 1:
        parser.error("--steps and --seeds must be positive")
    rows, meta = bench(args.steps, args.seeds, args.robot, args.seed)
    text = (
        f"# Safety filter vs bare controller, per step ({meta['robot']}, {meta['steps']} forest states)\n\n"
        f"Machine: {machine()}\n\n{markdown_table(rows)}\n\n"
        "'projected %': share of steps where the filter changed the proposal (it ran the SOS program).\n"
    )
    publish(args.out, "bench_filter.md", text)
    return text


if __name__ == "__main__":
    main()
