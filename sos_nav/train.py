"""Train stable-baselines3 agents on the sos-nav forest with and without the safety filter, then compare.

Examples::

    sos-nav train --algo ppo --timesteps 200000 --parallel   # both arms, side by side
    sos-nav train --algo sac --filter --timesteps 50000       # only the filtered arm
    python scripts/train_rl.py ...                            # the same, from a checkout

For each arm (``filtered`` / ``unfiltered``) the model, its ``config.json`` and its training
episodes go to ``<out>/<name>/<algo>_<arm>/``; the policy is then evaluated on
``--eval-episodes`` unseen forests (seeds ``--eval-seed``, ``+1``, ...). The report
``<out>/<name>/report.md`` (+ ``.csv`` per episode, ``summary.csv``, ``learning_curves.png``:
return, success and collisions per episode during training, and ``eval_trajectories.png``)
compares the arms.
The forest variant and the hyperparameters are the dataclasses of :mod:`agents.rl.config`.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .reports import markdown_table, plot_trajectories, write_csv

ARMS = {"on": (True,), "off": (False,), "both": (True, False)}
#: Evaluation forests drawn in eval_trajectories.png (each arm's runs on them side by side).
TRAJECTORY_PANELS = 3


def arm_name(filtered: bool) -> str:
    return "filtered" if filtered else "unfiltered"


def run_arm(job: dict) -> dict:
    """Train and evaluate one arm (runs in a worker process with ``--parallel``)."""
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    from agents.rl import ForestTask, algo_config, evaluate, train

    task = replace(ForestTask(), **job["task_overrides"])
    hparams = algo_config(job["algo"], **job["hyperparameters"])
    run = train(
        job["algo"],
        job["filtered"],
        task=task,
        hyperparameters=hparams,
        timesteps=job["timesteps"],
        max_minutes=job["max_minutes"],
        n_envs=job["n_envs"],
        vec_env=job["vec_env"],
        workers=job.get("workers", 1),
        seed=job["seed"],
        progress=job["progress"],
        out_dir=job["out_dir"],
    )
    summary = evaluate(run.model, task, job["filtered"], n_episodes=job["eval_episodes"], first_seed=job["eval_seed"])
    # The policy as trained (actions sampled) on the same forests: a deterministic policy can
    # settle where its mean action is one the filter holds at zero.
    sampled = evaluate(
        run.model,
        task,
        job["filtered"],
        n_episodes=job["eval_episodes"],
        first_seed=job["eval_seed"],
        deterministic=False,
    )
    return {
        "arm": arm_name(job["filtered"]),
        "filtered": job["filtered"],
        "timesteps": run.timesteps,
        "train_time_s": run.train_time,
        "stopped_early": run.stopped_early,
        "train_episodes": len(run.episodes),
        "train_collisions": run.collisions,
        "train_uncertified": run.uncertified,
        "train_failures": run.failures,
        "episodes": [asdict(e) for e in run.episodes],
        "eval": summary.as_dict(),
        "eval_sampled": sampled.as_dict(),
        "eval_rows": summary.rows,
        "eval_trajectories": summary.trajectories,
        "path": str(run.path),
    }


def _summary_row(result: dict) -> dict:
    e = result["eval"]
    return {
        "arm": result["arm"],
        "timesteps": result["timesteps"],
        "train_minutes": round(result["train_time_s"] / 60.0, 1),
        "train_episodes": result["train_episodes"],
        "train_collisions": result["train_collisions"],
        "train_uncertified": result["train_uncertified"],
        "eval_episodes": e["episodes"],
        "eval_success_rate": round(e["success_rate"], 3),
        "eval_success_rate_sampled": round(result["eval_sampled"]["success_rate"], 3),
        "eval_collisions_sampled": result["eval_sampled"]["collisions"],
        "eval_collisions": e["collisions"],
        "eval_collision_episodes": e["collision_episodes"],
        "eval_return": f"{e['mean_return']:.2f} +- {e['std_return']:.2f}",
        "eval_mean_length": round(e["mean_length"], 1),
        "eval_filter_interventions": e["filter_interventions"],
        "eval_uncertified": e["uncertified"],
    }


def _markdown(algo: str, rows: list[dict], command: str, task_text: str) -> str:
    lines = [
        f"# {algo.upper()} on the sos-nav forest, with and without the safety filter",
        "",
        f"`{command}`",
        "",
        task_text,
        "",
        markdown_table(rows),
        "",
        "Success: the goal reached with zero collisions. Collisions: contact onsets (a contact ends the",
        "episode). Evaluation uses the deterministic policy on forests the agents never trained on;",
        "the `_sampled` columns the same policy with its actions sampled (as in training), same forests.",
        "",
        "![learning curves](learning_curves.png)",
        "",
        f"Evaluation runs on the first {TRAJECTORY_PANELS} evaluation forests, footprints every 2 s:",
        "",
        "![evaluation trajectories](eval_trajectories.png)",
    ]
    return "\n".join(lines) + "\n"


def _rolling(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) == 0:
        return values
    window = max(1, min(window, len(values)))
    c = np.cumsum(np.insert(values.astype(float), 0, 0.0))
    out = np.empty(len(values))
    for i in range(len(values)):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def _plot(results: list[dict], path: Path, window: int = 20) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    labels = ("episode return", "success rate", "collisions per episode")
    keys = ("episode_return", "success", "collisions")
    for result in results:
        eps = result["episodes"]
        if not eps:
            continue
        t = np.array([e["timestep"] for e in eps])
        for ax, key in zip(axes, keys, strict=True):
            y = np.array([float(e[key]) for e in eps])
            ax.plot(t, _rolling(y, window), label=f"{result['arm']} ({window}-episode mean)")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("training timesteps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None, prog: str | None = None) -> list[dict]:
    from agents.rl import ForestTask

    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    parser.add_argument(
        "--filter",
        nargs="?",
        const="on",
        choices=sorted(ARMS),
        default="both",
        help="train with the safety filter (on; a bare --filter), without it (off) or both arms (default)",
    )
    parser.add_argument("--timesteps", type=int, default=200_000, help="training budget per arm")
    parser.add_argument("--max-minutes", type=float, default=None, help="also stop an arm after this wall time")
    parser.add_argument("--n-envs", "--num-envs", dest="n_envs", type=int, default=2, help="training worlds per arm")
    parser.add_argument(
        "--vec-env",
        choices=("dummy", "subproc", "vector"),
        default="dummy",
        help="how the worlds are stepped: SB3's DummyVecEnv / SubprocVecEnv of single PyBullet envs, or the "
        "batched sos-nav vector env with the batched safety filter (vector)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="processes stepping the worlds of --vec-env vector (one per core)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation forest seed")
    parser.add_argument("--parallel", action="store_true", help="train the arms in parallel processes")
    parser.add_argument("--length", type=float, default=ForestTask.length, help="forest length, m")
    parser.add_argument("--width", type=float, default=ForestTask.width, help="forest width, m")
    parser.add_argument("--max-episode-steps", type=int, default=ForestTask.max_episode_steps)
    parser.add_argument("--hp", action="append", default=[], help="hyperparameter override key=value")
    parser.add_argument("--out", default="results/rl")
    parser.add_argument("--name", default=None, help="run directory (default: <algo>_forest)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.timesteps < 1 or args.n_envs < 1 or args.eval_episodes < 1:
        parser.error("--timesteps, --n-envs and --eval-episodes must be positive")
    if args.workers != 1 and (args.vec_env != "vector" or not 1 <= args.workers <= args.n_envs):
        parser.error("--workers needs --vec-env vector and 1 <= --workers <= --n-envs")

    hyperparameters = {}
    for item in args.hp:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--hp expects key=value, got {item!r}")
        try:
            default = getattr(_defaults(args.algo), key)
            if isinstance(default, tuple):
                hyperparameters[key] = tuple(int(v) for v in value.split(","))
            else:
                hyperparameters[key] = type(default)(value)
        except AttributeError:
            parser.error(f"unknown {args.algo} hyperparameter {key!r}")
        except ValueError:
            parser.error(f"--hp {key}: cannot read {value!r}")
    task_overrides = {"length": args.length, "width": args.width, "max_episode_steps": args.max_episode_steps}
    task = replace(ForestTask(), **task_overrides)
    out = Path(args.out) / (args.name or f"{args.algo}_forest")
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        {
            "algo": args.algo,
            "filtered": filtered,
            "task_overrides": task_overrides,
            "hyperparameters": hyperparameters,
            "timesteps": args.timesteps,
            "max_minutes": args.max_minutes,
            "n_envs": args.n_envs,
            "vec_env": args.vec_env,
            "workers": args.workers,
            "seed": args.seed,
            "eval_episodes": args.eval_episodes,
            "eval_seed": args.eval_seed,
            "progress": not args.no_progress,
            "out_dir": str(out / f"{args.algo}_{arm_name(filtered)}"),
        }
        for filtered in ARMS[args.filter]
    ]
    if args.parallel and len(jobs) > 1:
        with ProcessPoolExecutor(len(jobs), mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(run_arm, jobs))
    else:
        results = [run_arm(job) for job in jobs]

    rows = [_summary_row(r) for r in results]
    command = f"{parser.prog} " + " ".join(argv if argv is not None else sys.argv[1:])
    task_text = (
        f"Task: `{task.env_id}`, {task.length:g} m x {task.width:g} m, density {task.density[0]:g} -> "
        f"{task.density[1]:g} trees/m^2, {task.control_rate:g} Hz, at most {task.max_episode_steps} steps, "
        f"goal tolerance {task.goal_tolerance:g} m (any heading), a contact ends the episode; "
        f"{args.n_envs} envs ({args.vec_env}{f', {args.workers} processes' if args.workers > 1 else ''}), "
        f"seed {args.seed}; evaluation seeds "
        f"{args.eval_seed}..{args.eval_seed + args.eval_episodes - 1}."
    )
    report = _markdown(args.algo, rows, command, task_text)
    (out / "report.md").write_text(report)
    write_csv(out / "summary.csv", rows)
    write_csv(out / "report.csv", [{"arm": r["arm"], **row} for r in results for row in r["eval_rows"]])
    _plot(results, out / "learning_curves.png")
    shown = [
        {**t, "label": f"{r['arm']}, seed {t['seed']}"}
        for r in results
        for t in r["eval_trajectories"][:TRAJECTORY_PANELS]
    ]
    plot_trajectories(shown, out / "eval_trajectories.png", footprint_every=20)
    print(report)
    print(f"report: {out / 'report.md'} (report.csv, summary.csv, learning_curves.png, eval_trajectories.png)")
    print(f"models: {out}/<algo>_<arm>/model.zip with config.json")
    return rows


def _defaults(algo: str):
    from agents.rl import algo_config

    return algo_config(algo)


if __name__ == "__main__":
    main()
