"""How far does a push shove the walking A1 off its path? The margin a safety controller needs.

    python scripts/a1_push_displacement.py [--impulse 3] [--payloads 0 5] [--friction 0.5]
                                           [--phases 10] [--directions 8] [--horizon 1]
                                           [--out docs/results]

For each command (standing; vx = 0.5; vy = 0.5; wz = 1; vx = 0.5 with wz = 1 m/s, rad/s) and each
payload, the A1 stands up on a flat plane of friction ``--friction`` (``envs.a1.disturbances``),
walks 3 s (the controller's load estimate settles) and then, from the same simulator and controller
state (``p.saveState`` and a copy of the controller), walks ``--horizon`` s twice: unpushed, and
pushed at the first physics step with ``--impulse`` N s on the trunk's centre of mass, in each of
``--directions`` horizontal directions, at ``--phases`` instants spread over one trot cycle. The
displacement is the distance between the two trunk planar poses (trunk link origin, the pose
IndoorA1-v0 places its footprint at) at each physics step, ``|dxy|`` and ``|dxy| + R |dyaw|`` with
``R`` the circumradius of the default ``"a1"`` footprint (the footprint-point displacement bound the
env's ``motion_error`` also uses). Reported: the largest over the first 0.25 s (IndoorA1-v0's
``command_horizon``: the time each command is certified for) and over the whole horizon, and when
the largest occurred.

Second, the body's reach under pushes: walks of 8 s at the commands above (16 s of commands switched
at random every 0.4 s, seed 0) with pushes every ``--coverage-interval`` s on average
(:class:`envs.a1.disturbances.PushSchedule`, seed 0), measured every physics step as
``scripts/a1_footprint_coverage.py`` does (:func:`envs.a1.coverage.measure_walk`): how far the links
reach from the trunk origin, against the default ``"a1"`` footprint (:data:`envs.indoor.A1_FOOTPRINT_EXTENTS`).

Writes ``a1_push_displacement.md`` under ``--out`` (nothing with ``--out ''``).
"""

from __future__ import annotations

import argparse
import copy
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table  # noqa: E402

from envs.a1 import A1Simulation  # noqa: E402
from envs.a1.coverage import DIRECTIONS, measure_walk, random_schedule  # noqa: E402
from envs.a1.disturbances import PushSchedule, apply_payload, set_ground_friction  # noqa: E402
from envs.indoor import A1_FOOTPRINT_EXTENTS, a1_footprint  # noqa: E402

COMMANDS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("stand", (0.0, 0.0, 0.0)),
    ("vx 0.5", (0.5, 0.0, 0.0)),
    ("vy 0.5", (0.0, 0.5, 0.0)),
    ("wz 1", (0.0, 0.0, 1.0)),
    ("vx 0.5, wz 1", (0.5, 0.0, 1.0)),
)
#: IndoorA1-v0's command_horizon, s.
COMMAND_HORIZON = 0.25


def _fork(sim: A1Simulation):
    """The simulator's and the controller's state (restore with :func:`_restore`)."""
    c = sim.controller
    memo = {id(c.qp): c.qp, id(c.robot): c.robot}
    return p.saveState(physicsClientId=sim.client), copy.deepcopy(c, memo)


def _restore(sim: A1Simulation, state) -> None:
    sid, controller = state
    p.restoreState(stateId=sid, physicsClientId=sim.client)
    memo = {id(controller.qp): controller.qp, id(controller.robot): controller.robot}
    sim.controller = copy.deepcopy(controller, memo)


def _walk(sim: A1Simulation, steps: int, force: np.ndarray | None = None) -> np.ndarray:
    """``(steps, 3)`` planar poses after each physics step; ``force`` on the first step only."""
    poses = np.zeros((steps, 3))
    for k in range(steps):
        sim.controller.step()
        if k == 0 and force is not None:
            com = p.getBasePositionAndOrientation(sim.robot.body, physicsClientId=sim.client)[0]
            p.applyExternalForce(sim.robot.body, -1, force.tolist(), com, p.WORLD_FRAME, physicsClientId=sim.client)
        p.stepSimulation(physicsClientId=sim.client)
        poses[k] = sim.robot.read_state().planar_pose
    return poses


def measure(
    command, payload: float, friction: float, impulse: float, phases: int, directions: int, horizon: float
) -> dict:
    radius = a1_footprint().radius
    with A1Simulation() as sim:
        apply_payload(sim.client, sim.robot.body, payload)
        set_ground_friction(sim.client, sim.plane, sim.robot.body, friction)
        sim.reset()
        for _ in range(round(1.5 / sim.time_step)):
            sim.step()
        sim.controller.set_command(*command)
        for _ in range(round(3.0 / sim.time_step)):
            sim.step()
        dt = sim.time_step
        steps, early = round(horizon / dt), round(COMMAND_HORIZON / dt)
        period = sim.controller.gait.period
        start = _fork(sim)
        worst = {"xy_025": 0.0, "pose_025": 0.0, "xy": 0.0, "pose": 0.0, "t_peak": 0.0}
        mass = float(
            sum(
                p.getDynamicsInfo(sim.robot.body, j, physicsClientId=sim.client)[0]
                for j in range(-1, p.getNumJoints(sim.robot.body, physicsClientId=sim.client))
            )
        )
        for i in range(phases):
            _restore(sim, start)
            _walk(sim, round(i * period / phases / dt))
            here = _fork(sim)
            base = _walk(sim, steps)
            for j in range(directions):
                _restore(sim, here)
                a = 2.0 * math.pi * j / directions
                pushed = _walk(sim, steps, np.array([math.cos(a), math.sin(a), 0.0]) * impulse / dt)
                dxy = np.hypot(*(pushed[:, :2] - base[:, :2]).T)
                dyaw = np.abs((pushed[:, 2] - base[:, 2] + math.pi) % (2 * math.pi) - math.pi)
                dpose = dxy + radius * dyaw
                worst["xy_025"] = max(worst["xy_025"], float(dxy[:early].max()))
                worst["pose_025"] = max(worst["pose_025"], float(dpose[:early].max()))
                if dpose.max() > worst["pose"]:
                    worst["t_peak"] = float((np.argmax(dpose) + 1) * dt)
                worst["xy"] = max(worst["xy"], float(dxy.max()))
                worst["pose"] = max(worst["pose"], float(dpose.max()))
            p.removeState(here[0], physicsClientId=sim.client)
        p.removeState(start[0], physicsClientId=sim.client)
    worst["dv"] = impulse / mass
    return worst


class PushedSimulation(A1Simulation):
    """An :class:`A1Simulation` with a payload, a ground friction and pushes (after ``start`` s)."""

    def __init__(self, payload: float, friction: float, impulse: float, interval: float, start: float = 1.6):
        super().__init__()
        apply_payload(self.client, self.robot.body, payload)
        set_ground_friction(self.client, self.plane, self.robot.body, friction)
        self.pushes = PushSchedule(impulse, interval)
        self.pushes.reset(np.random.default_rng(0))
        self._start, self._clock = start, 0.0

    def step(self) -> None:
        self.controller.step()
        if self.time >= self._start:
            force = self.pushes.due(self._clock, self.time_step)
            self._clock += self.time_step
            if force is not None:
                com = p.getBasePositionAndOrientation(self.robot.body, physicsClientId=self.client)[0]
                p.applyExternalForce(
                    self.robot.body, -1, force.tolist(), com, p.WORLD_FRAME, physicsClientId=self.client
                )
        p.stepSimulation(physicsClientId=self.client)
        self.time += self.time_step


def reach_under_pushes(payload: float, friction: float, impulse: float, interval: float) -> list[dict]:
    front, rear, half_width = A1_FOOTPRINT_EXTENTS
    bounds = np.array([front, rear, half_width, half_width])
    schedules = [(label, [(8.0, command)]) for label, command in COMMANDS if label != "stand"]
    schedules.append(("switching every 0.4 s", random_schedule(16.0, 0.4, (0.5, 0.5, 1.0), np.random.default_rng(0))))
    rows = []
    for label, schedule in schedules:
        sim = PushedSimulation(payload, friction, impulse, interval)
        try:
            cov = measure_walk(schedule, (0.63, 0.3), sim=sim)
        finally:
            sim.close()
        row = {"command": label, "payload (kg)": f"{payload:g}", "pushes": sim.pushes.count, "falls": cov.falls}
        row.update({f"{d} (m)": f"{e:.3f}" for d, e in zip(DIRECTIONS, cov.extent, strict=True)})
        row["least spare to the 'a1' footprint (m)"] = f"{float(np.min(bounds - cov.extent)):+.3f}"
        row["worst link"] = cov.worst_link
        rows.append(row)
        print(" | ".join(str(v) for v in row.values()), flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--impulse", type=float, default=3.0, help="push, N s (default: 3)")
    parser.add_argument("--payloads", type=float, nargs="+", default=[0.0, 5.0], help="trunk payloads, kg")
    parser.add_argument("--friction", type=float, default=0.5, help="foot-ground friction (default: 0.5)")
    parser.add_argument("--phases", type=int, default=10, help="push instants per trot cycle (default: 10)")
    parser.add_argument("--directions", type=int, default=8, help="push directions (default: 8)")
    parser.add_argument("--horizon", type=float, default=1.0, help="seconds followed after a push (default: 1)")
    parser.add_argument(
        "--coverage-interval",
        type=float,
        default=0.5,
        help="mean seconds between pushes in the reach walks (default: 0.5; 0: skip them)",
    )
    parser.add_argument("--out", default="docs/results", help="report folder ('' for none)")
    args = parser.parse_args(argv)
    if args.horizon < COMMAND_HORIZON:
        parser.error(f"--horizon must be at least {COMMAND_HORIZON} s")
    t0 = time.time()
    rows = []
    for payload in args.payloads:
        for label, command in COMMANDS:
            w = measure(command, payload, args.friction, args.impulse, args.phases, args.directions, args.horizon)
            rows.append(
                {
                    "command": label,
                    "payload (kg)": f"{payload:g}",
                    "velocity jump (m/s)": f"{w['dv']:.3f}",
                    "max abs dxy in 0.25 s (cm)": f"{100 * w['xy_025']:.1f}",
                    "max abs dxy + R abs dyaw in 0.25 s (cm)": f"{100 * w['pose_025']:.1f}",
                    f"max abs dxy in {args.horizon:g} s (cm)": f"{100 * w['xy']:.1f}",
                    f"max abs dxy + R abs dyaw in {args.horizon:g} s (cm)": f"{100 * w['pose']:.1f}",
                    "largest at (s)": f"{w['t_peak']:.2f}",
                }
            )
            print(" | ".join(rows[-1].values()), flush=True)
    reach = []
    if args.coverage_interval > 0:
        for payload in args.payloads:
            reach += reach_under_pushes(payload, args.friction, args.impulse, args.coverage_interval)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        argv_text = " ".join(sys.argv[1:]) if argv is None else " ".join(argv)
        text = [
            "# A1 push displacement",
            "",
            f"`python scripts/a1_push_displacement.py {argv_text}`".replace(" `", "`"),
            "",
            f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {time.time() - t0:.0f} s. Push {args.impulse:g} N s "
            f"on the trunk's centre of mass, {args.directions} directions x {args.phases} instants of the trot "
            f"cycle per row, friction {args.friction:g}; displacement of the pushed walk's trunk planar pose "
            f"from the unpushed one's, from the same state (script docs). R = {a1_footprint().radius:.3f} m, "
            "the circumradius of the 'a1' footprint.",
            "",
            markdown_table(rows),
            "",
        ]
        if reach:
            text += [
                "## The body's reach under pushes",
                "",
                f"Pushes of {args.impulse:g} N s every {args.coverage_interval:g} s on average (seed 0), friction "
                f"{args.friction:g}; front / rear / left / right: how far the links reach from the trunk origin "
                "(every physics step, as scripts/a1_footprint_coverage.py measures it); the 'a1' footprint runs "
                f"{A1_FOOTPRINT_EXTENTS[1]:g} m behind to {A1_FOOTPRINT_EXTENTS[0]:g} m ahead, "
                f"{A1_FOOTPRINT_EXTENTS[2]:g} m to each side (negative spare: outside it).",
                "",
                markdown_table(reach),
                "",
            ]
        (out / "a1_push_displacement.md").write_text("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
