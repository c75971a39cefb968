"""Sweeps: job validation, and the backends give the same per-seed results."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from sos_nav.evaluation import METHODS, Job, make_jobs, parse_env_args, run_job, run_jobs

SHORT = 120  # steps per run: enough to reach the first trees


def sweep(methods=("sos", "rmp_aggressive"), seeds=(0, 1)) -> list[Job]:
    return make_jobs("forest", methods, ["rectangle"], seeds, {"length": 12.0}, SHORT)


def test_jobs_are_validated():
    with pytest.raises(ValueError, match="unknown world"):
        Job("moon", "sos", "rectangle", 0)
    with pytest.raises(ValueError, match="unknown method"):
        Job("forest", "teleport", "rectangle", 0)
    with pytest.raises(ValueError, match="backend"):
        run_jobs(sweep(), backend="slurm")
    with pytest.raises(ValueError, match="workers"):
        run_jobs(sweep(), workers=0)
    assert run_jobs([]) == []


def test_every_method_has_a_label_and_builds():
    assert set(METHODS) == {"sos", "sos_paper", "rmp_conservative", "rmp_aggressive", "cbf", "cbf3", "dwa", "mppi"}
    for name in METHODS:
        r = run_job(Job("lturn", name, "rectangle", 0, max_steps=5))
        assert r.metrics["steps"] == 5 and len(r.poses) == 6
        # Every command goes through the same independent check: ours never fails it and never
        # claims a certificate it does not have; a baseline's count is at most its moving steps.
        moving = int(sum(np.any(r.poses[1:] != r.poses[:-1], axis=1)))
        assert r.false_claims == 0 and 0 <= r.uncertified <= moving
        if name.startswith("sos"):
            assert r.uncertified == 0


def test_make_jobs_runs_every_method_on_the_same_seeds():
    jobs = make_jobs("forest", ["sos", "cbf"], ["rectangle"], range(3, 6))
    assert [(j.method, j.seed) for j in jobs] == [(m, s) for m in ("sos", "cbf") for s in (3, 4, 5)]


def test_parse_env_args():
    assert parse_env_args(["length=12", "robot=ellipse", "density=[0.1, 0.2]"]) == {
        "length": 12,
        "robot": "ellipse",
        "density": [0.1, 0.2],
    }
    with pytest.raises(ValueError, match="key=value"):
        parse_env_args(["length"])


def test_process_pool_matches_in_process_and_keeps_job_order():
    jobs = sweep()
    serial = run_jobs(jobs, workers=1, progress=False)
    pooled = run_jobs(jobs, workers=2, progress=False)
    assert [r.job for r in pooled] == jobs
    assert [r.per_seed() for r in pooled] == [r.per_seed() for r in serial]
    for a, b in zip(serial, pooled, strict=True):
        np.testing.assert_array_equal(a.poses, b.poses)


def test_ray_backend_matches_processes_on_a_4_run_sweep():
    ray = pytest.importorskip("ray", reason="the Ray backend needs the optional extra: pip install 'sos-nav[cluster]'")
    jobs = sweep(seeds=(0, 1))
    assert len(jobs) == 4
    processes = run_jobs(jobs, workers=2, backend="process", progress=False)
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        on_ray = run_jobs(jobs, workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert [r.job for r in on_ray] == jobs
    assert [r.per_seed() for r in on_ray] == [r.per_seed() for r in processes]
    for a, b in zip(processes, on_ray, strict=True):
        np.testing.assert_array_equal(a.poses, b.poses)


def test_ray_backend_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(RuntimeError, match=r"sos-nav\[cluster\]"):
        run_jobs(sweep(seeds=(0,)), backend="ray", progress=False)
