"""Micro-benchmark of ``FreeRegionExtractor.extract``: the compiled code against the numpy code
it replaced (the frozen copy in ``tests/envs/free_region_reference.py``), on real forest scans.

    PYTHONPATH=. python scripts/bench_free_region.py --steps 300 --blocks 10

The inputs are captured by stepping ``SOSNav/Forest-v0`` with the SOS tracker and recording every
call of ``extract`` (points, target, ranges, pose, inflation, unseen). Both extractors then run
the same calls in alternating blocks (one block = every captured call once, in order, so the
last-valid state evolves as in the episode); per-call times are pooled over the blocks. The
outputs are compared too (every face coefficient, status, seed, point count). Prints a Markdown
table; machines are shared and noisy, compare rows of one run only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import envs  # noqa: E402, F401
from agents import SOSTrackerAgent  # noqa: E402
from envs.free_region import FreeRegionExtractor  # noqa: E402
from tests.envs import free_region_reference as reference  # noqa: E402

OPTIONS = ("margin", "beam_spacing", "max_range", "seed_length", "seed_backoff", "box_margin", "noise_floor")


def capture(robot: str = "rectangle", n_steps: int = 300, seed: int = 0) -> tuple[list[dict], dict]:
    """The arguments of every ``extract`` call while the SOS tracker drives ``n_steps`` steps of
    ``SOSNav/Forest-v0`` (resetting at episode ends), and the env extractor's options."""
    calls: list[dict] = []
    original = FreeRegionExtractor.extract

    def spy(self, points, target, ranges=None, world_pose=None, inflation=None, unseen=0.0, reuse_last_valid=True):
        calls.append(
            {
                "points": np.array(points, dtype=float).reshape(-1, 2),
                "target": np.array(target, dtype=float),
                "ranges": None if ranges is None else np.array(ranges, dtype=float),
                "world_pose": world_pose,
                "inflation": None if inflation is None else np.array(inflation, dtype=float),
                "unseen": float(unseen),
                "reuse_last_valid": bool(reuse_last_valid),
            }
        )
        return original(self, points, target, ranges, world_pose, inflation, unseen, reuse_last_valid)

    FreeRegionExtractor.extract = spy
    try:
        env = gym.make("SOSNav/Forest-v0", robot=robot)
        try:
            obs, info = env.reset(seed=seed)
            agent = SOSTrackerAgent.for_env(env)
            for _ in range(n_steps):
                action, _ = agent.predict(obs, info)
                obs, _, term, trunc, info = env.step(action)
                if term or trunc:
                    obs, info = env.reset()
            ex = env.unwrapped._extractor
            options = {name: getattr(ex, name) for name in OPTIONS}
            shape = env.unwrapped.robot
        finally:
            env.close()
    finally:
        FreeRegionExtractor.extract = original
    return calls, {"robot": shape, **options}


def _call(extractor, c: dict):
    return extractor.extract(
        c["points"], c["target"], c["ranges"], c["world_pose"], c["inflation"], c["unseen"], c["reuse_last_valid"]
    )


def _same(a, b) -> bool:
    return (
        np.array_equal(a.region.A, b.region.A)
        and np.array_equal(a.region.b, b.region.b)
        and (a.status, a.seed_length, a.n_points, a.footprint_margin)
        == (b.status, b.seed_length, b.n_points, b.footprint_margin)
    )


def bench_free_region(robot: str = "rectangle", n_steps: int = 300, blocks: int = 10, seed: int = 0) -> list[dict]:
    """Per-call times (us) of the numpy reference and the compiled extractor on the same captured
    forest calls, in alternating blocks; rows for the Markdown table."""
    calls, options = capture(robot, n_steps, seed)
    shape = options.pop("robot")
    impls = {
        "numpy (reference)": reference.FreeRegionExtractor(shape, **options),
        "compiled": FreeRegionExtractor(shape, **options),
    }
    for ex in impls.values():  # warm up (and the first outputs compared)
        ex.reset()
    equal = all(_same(_call(impls["compiled"], c), _call(impls["numpy (reference)"], c)) for c in calls)
    times: dict[str, list[float]] = {name: [] for name in impls}
    for _ in range(blocks):
        for name, ex in impls.items():
            ex.reset()
            for c in calls:
                t0 = time.perf_counter()
                _call(ex, c)
                times[name].append(time.perf_counter() - t0)
    hits = np.array([len(c["points"]) for c in calls])
    rows = []
    for name, t in times.items():
        t = 1e6 * np.asarray(t)
        rows.append(
            {
                "robot": robot,
                "extract": name,
                "calls": len(calls),
                "points per call": f"{hits.mean():.0f} ({hits.min()}-{hits.max()})",
                "median us": f"{np.median(t):.1f}",
                "p99 us": f"{np.percentile(t, 99):.1f}",
                "equal outputs": "yes" if equal else "NO",
            }
        )
    old, new = (float(np.median(times[k])) for k in impls)
    rows[-1]["speed-up"] = f"{old / new:.1f}x"
    rows[0]["speed-up"] = "1x"
    return rows


def markdown(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for row in rows for k in row))
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(row.get(k, "")) for k in keys) + " |" for row in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", nargs="+", default=["rectangle"], help="names from envs.robots.ROBOT_NAMES")
    parser.add_argument("--steps", type=int, default=300, help="env steps captured per robot")
    parser.add_argument("--blocks", type=int, default=10, help="alternating timing blocks")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = [row for robot in args.robots for row in bench_free_region(robot, args.steps, args.blocks, args.seed)]
    print(markdown(rows))


if __name__ == "__main__":
    main()
