"""The gymnasium safety filter: any policy's twist, projected into the certified safe set.

``SafetyFilter(gym.make("SOSNav/Forest-v0"))`` is the whole integration. The wrapper works with
any environment that implements :class:`SafetyFilterEnv`; the sos-nav environments do.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from .action_filter import ActionCertifier, FilterResult
from .controller import ControllerConfig
from .exceptions import ConfigError, InputError
from .execution import ExecutionModel
from .geometry import Polytope, Shape


@runtime_checkable
class SafetyFilterEnv(Protocol):
    """What :class:`SafetyFilter` needs from an environment (``env.unwrapped``).

    * ``robot``: the robot shape, a :class:`sos_safety.Shape` in the body frame;
    * ``control_dt``: seconds each action is held for;
    * ``action_space``: a ``Box`` of shape ``(3,)``, the body twist ``(v_x, v_y, omega_z)`` in
      m/s and rad/s, applied as ``T_{t+1} = T_t exp(control_dt V)`` (exact SE(2) integration);
      for a 3D ``robot`` a ``Box`` of shape ``(6,)``, ``V = (omega, v)`` on SE(3);
    * ``reset()`` and every ``step()`` return ``info["free_region"]``: the convex free region
      around the robot now, a :class:`sos_safety.Polytope` in the body frame, whose points are
      free of obstacles (any safety margin already applied).

    Optionally ``command_horizon`` (seconds, >= ``control_dt``): how long each command must stay
    safe when held. A kinematic robot needs one control period; a walking robot cannot change
    its velocity within one, so its env asks for its braking time and every command is then
    certified over that horizon (the whole swept motion), which keeps room to slow down.
    Optionally ``command_margin`` (metres): clearance from every face that commands should keep,
    for a robot whose body sways off the commanded motion (a trot's sideways sway); it becomes
    ``ControllerConfig.margin``.
    """

    robot: Shape
    control_dt: float
    action_space: gym.Space


def config_for_env(env: gym.Env, **overrides: Any) -> ControllerConfig:
    """Controller settings matched to a :class:`SafetyFilterEnv`.

    ``dt`` is the env's control period (or its ``command_horizon`` when it has one) and the
    limits are its action bounds, ``margin`` its ``command_margin`` (0 when it has none) plus
    the clearance its declared twist error needs (:func:`deviation_margin`)
    (``v_max = min(high[0], high[1])``: the program bounds ``|v|`` by a disk inside the box),
    the whole motion over the step is certified (``certify_sweep=True``), ``Q_p = diag(5, 2)``
    as in the paper and ``Q_R = I`` (the paper's 0.1 I lets the rectangle reach narrow gaps
    nose-first and wedge; see :func:`agents.tracker_config`). Any field can be overridden.

    A 3D env (a 3D ``robot``, actions ``(omega, v)`` in R^6): ``omega_max`` and ``v_max`` are the
    smallest bounds of the angular and linear components (the program's rotations have
    ``|omega| = omega_max``, so every component stays in its box), ``Q_p = diag(5, 2, 2)``,
    ``Q_R = I_9``, the whole helix certified (``certify_sweep=True``, from the end pose).
    """
    u = env.unwrapped
    _check_protocol(u)
    high = np.asarray(u.action_space.high, dtype=float)
    horizon = float(getattr(u, "command_horizon", u.control_dt))
    if u.robot.dim == 3:
        if horizon > u.control_dt * (1 + 1e-9):
            raise ConfigError("a 3D env's command_horizon must be its control_dt (the 3D sweep has one sub-step)")
        settings3: dict[str, Any] = {
            "dt": float(u.control_dt),
            "omega_max": float(high[:3].min()),
            "v_max": float(high[3:].min()),
            "Q_p": np.diag([5.0, 2.0, 2.0]),
            "Q_R": np.eye(9),
            "certify_sweep": True,
            "margin": float(getattr(u, "command_margin", 0.0)),
        }
        settings3.update(overrides)
        return ControllerConfig(**settings3)
    settings: dict[str, Any] = {
        "dt": max(horizon, float(u.control_dt)),
        # Sub-steps every ~0.06 s keep the sweep's arc bound small over a long horizon.
        "sweep_substeps": max(1, math.ceil(horizon / 0.0625 - 1e-9)) if horizon > u.control_dt else 1,
        "v_max": float(min(high[0], high[1])),
        "omega_max": float(high[2]),
        "Q_p": np.diag([5.0, 2.0]),
        "Q_R": np.eye(4),
        "certify_sweep": True,
        "margin": float(getattr(u, "command_margin", 0.0)) + deviation_margin(env),
    }
    settings.update(overrides)
    return ControllerConfig(**settings)


def deviation_margin(env: gym.Env) -> float:
    """The clearance from every face that the env's declared twist error needs over the command
    latency and one certified horizon, at the action box's largest speeds
    (:meth:`sos_safety.execution.ExecutionModel.motion_margin`); 0 without twist error."""
    u = env.unwrapped
    high = np.asarray(u.action_space.high, dtype=float)
    horizon = max(float(getattr(u, "command_horizon", u.control_dt)), float(u.control_dt))
    return execution_model_for_env(env).motion_margin(horizon, float(np.hypot(high[0], high[1])), float(high[2]))


def execution_model_for_env(env: gym.Env) -> ExecutionModel:
    """The env's declared execution faults (``env.unwrapped.faults``: ``command_latency`` and
    ``twist_error``, see :mod:`envs.faults`) as an :class:`~sos_safety.execution.ExecutionModel`
    for the robot's shape; the trivial model for an env without faults."""
    u = env.unwrapped
    faults = getattr(u, "faults", None)
    radius = float(u.robot.radius)  # bounds |x| over the shape
    if faults is None:
        return ExecutionModel(body_radius=radius)
    if u.robot.dim == 3:
        if faults.command_latency or faults.twist_error:
            raise ConfigError(
                "command_latency and twist_error are modelled for planar robots only "
                "(sos_safety.execution bounds SE(2) motion); a 3D env must not declare them"
            )
        return ExecutionModel(body_radius=radius)
    return ExecutionModel(
        command_latency=float(faults.command_latency), twist_error=float(faults.twist_error), body_radius=radius
    )


def _check_protocol(u: object) -> None:
    missing = [name for name in ("robot", "control_dt", "action_space") if not hasattr(u, name)]
    if missing:
        raise ConfigError(
            f"SafetyFilter needs an env implementing sos_safety.wrappers.SafetyFilterEnv; "
            f"{type(u).__name__} lacks {', '.join(missing)}"
        )
    space = u.action_space
    if not isinstance(space, spaces.Box):
        raise ConfigError(f"SafetyFilter needs a Box action space (a body twist), got {type(space).__name__}")
    robot = u.robot
    if not isinstance(robot, Shape):
        raise ConfigError(f"env.unwrapped.robot must be a sos_safety shape, got {type(robot).__name__}")
    if robot.dim == 2 and space.shape != (3,):
        raise ConfigError(f"SafetyFilter needs a Box(3) action space (v_x, v_y, omega_z), got shape {space.shape}")
    if robot.dim == 3 and space.shape != (6,):
        raise ConfigError(f"a 3D robot needs a Box(6) action space (omega, v), got shape {space.shape}")
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ConfigError("SafetyFilter needs finite action bounds")
    if not np.allclose(space.low, -space.high) or np.any(space.high <= 0):
        raise ConfigError(f"SafetyFilter needs symmetric action bounds around 0, got {space.low} .. {space.high}")
    dt = u.control_dt
    if not isinstance(dt, numbers.Real) or isinstance(dt, bool) or not math.isfinite(dt) or dt <= 0:
        raise ConfigError(f"env.unwrapped.control_dt must be a positive number, got {dt!r}")


class SafetyFilter(gym.ActionWrapper):
    """Projects every proposed action into the set of twists certified to keep the robot inside
    the current free region (paper Sec. III, with the proposal's one-step pose as reference).

    Each step the proposal (clipped to the action box, as the env would) is certified as is and
    passes unchanged when it is safe; otherwise the SOS program returns the certified twist that
    minimises the paper's cost ``J`` to the pose the proposal would reach; when nothing moving
    is certified, or the solver fails, the zero twist is sent (see
    :mod:`sos_safety.action_filter`).

    Args:
        env: an environment implementing :class:`SafetyFilterEnv`.
        robot: the shape to certify; defaults to ``env.unwrapped.robot``.
        config: controller settings; defaults to :func:`config_for_env`. ``config.dt`` must be
            ``control_dt``, or longer with ``certify_sweep`` (the certificate must cover the
            pose after ``control_dt``), and the limits must lie inside the action box (a
            certified command is never clipped).
        pass_through: let certified proposals through unchanged (default True).

    ``info`` gains ``filter_active`` (the command changed), ``filter_correction`` (norm of the
    change), ``certified`` (the executed command passed the independent check), ``solve_time``
    (s), ``filter_status`` (see :data:`sos_safety.action_filter.FILTER_STATUSES`),
    ``proposed_action``, ``filtered_action``, and per-episode counts ``filter_interventions``,
    ``filter_failures`` (solver failures answered with the zero twist) and
    ``filter_uncertified`` (zero twists sent while the robot was outside the region).
    ``solve_time`` is wall-clock time, so Gymnasium's ``check_env`` determinism check (which
    compares infos) fails on the wrapped env by design; check the env itself.

    Raises:
        ConfigError: the env does not implement the protocol, its action space is not a
            ``Box(3)`` with symmetric finite bounds, ``info`` lacks ``free_region``, or the
            config does not match the env.
        InputError: an action contains NaN or inf, or has the wrong shape.
    """

    def __init__(
        self,
        env: gym.Env,
        robot: Shape | None = None,
        config: ControllerConfig | None = None,
        *,
        pass_through: bool = True,
    ):
        super().__init__(env)
        u = env.unwrapped
        _check_protocol(u)
        robot = u.robot if robot is None else robot
        config = config_for_env(env) if config is None else config
        _check_config(config, u, np.asarray(self.action_space.high, dtype=float))
        self.certifier = ActionCertifier(
            robot, config, pass_through=pass_through, low=self.action_space.low, high=self.action_space.high
        )
        self.execution = execution_model_for_env(env)
        self._region: Polytope | None = None
        self._in_flight: tuple = ()
        self.last_result: FilterResult | None = None
        self._counts = {"filter_interventions": 0, "filter_failures": 0, "filter_uncertified": 0}

    @property
    def config(self) -> ControllerConfig:
        return self.certifier.config

    def _take_region(self, info: dict) -> None:
        region = info.get("free_region") if isinstance(info, dict) else None
        if not isinstance(region, Polytope):
            raise ConfigError(
                "SafetyFilter needs info['free_region'] (a sos_safety.Polytope in the body frame) from reset() "
                f"and step(); {type(self.env.unwrapped).__name__} returned "
                f"{'no such key' if region is None else type(region).__name__}"
            )
        self._region = region
        self._in_flight = tuple(info.get("commands_in_flight", ()))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._take_region(info)
        self._counts = dict.fromkeys(self._counts, 0)
        self.last_result = None
        return obs, info

    def action(self, action):
        """The certified twist for ``action`` in the current free region.

        Returned in float64, exactly as certified: rounding it to the space's float32 could move
        a command that sits on a face of the certified set outside it by ~1e-8.
        """
        if self._region is None:
            raise gym.error.ResetNeeded("call reset() before step(): the filter needs the first free region")
        region = self._region
        if not self.execution.trivial:
            # Certify from where the robot will be when the command takes effect, against every
            # motion the twist error allows (sos_safety.execution).
            region, _ = self.execution.certification_frame(region, self._in_flight)
        result = self.certifier(region, action)
        self.last_result = result
        return result.action

    def step(self, action):
        safe = self.action(action)
        result = self.last_result
        obs, reward, terminated, truncated, info = self.env.step(safe)
        self._counts["filter_interventions"] += int(result.active)
        self._counts["filter_failures"] += int(result.failed)
        self._counts["filter_uncertified"] += int(not result.certified)
        info = dict(info)
        info.update(
            filter_active=result.active,
            filter_correction=result.correction,
            certified=result.certified,
            solve_time=result.solve_time,
            filter_status=result.status,
            proposed_action=result.proposed,
            filtered_action=result.action,
            **self._counts,
        )
        self._take_region(info)
        return obs, reward, terminated, truncated, info


# ----------------------------------------------------------------------------------------------
# Vector environments
# ----------------------------------------------------------------------------------------------
class _SubEnvSpec:
    """The :class:`SafetyFilterEnv` attributes of a vector env's sub-environments, read through
    ``VectorEnv.get_attr`` (so that :func:`config_for_env` and :func:`execution_model_for_env`
    work on it): ``robot`` and the optional ``command_horizon``, ``command_margin`` and ``faults``
    of the first sub-environment, ``control_dt`` (all sub-environments must agree), and
    ``single_action_space`` as the action space."""

    def __init__(self, venv: VectorEnv):
        self.action_space = venv.single_action_space
        try:
            dts = venv.get_attr("control_dt")
            self.robot = venv.get_attr("robot")[0]
        except Exception as exc:  # AttributeError in-process, a re-raised one from worker processes
            raise ConfigError(
                "VectorSafetyFilter needs sub-environments implementing sos_safety.wrappers.SafetyFilterEnv "
                f"(robot and control_dt, read with get_attr): {exc}"
            ) from exc
        if any(dt != dts[0] for dt in dts):
            raise ConfigError(f"VectorSafetyFilter needs one control_dt for all sub-environments, got {dts}")
        self.control_dt = dts[0]
        for name in ("command_horizon", "command_margin", "faults"):
            try:
                setattr(self, name, venv.get_attr(name)[0])
            except Exception:  # optional attributes
                pass

    @property
    def unwrapped(self) -> _SubEnvSpec:
        return self


def _check_config(config: ControllerConfig, u, high: np.ndarray) -> None:
    """The checks of :class:`SafetyFilter` on a config against the env it filters."""
    if not isinstance(config, ControllerConfig):
        raise ConfigError(f"config must be a sos_safety.ControllerConfig, got {type(config).__name__}")
    if config.dt < u.control_dt * (1.0 - 1e-9):
        raise ConfigError(
            f"config.dt = {config.dt} s is shorter than the env's control_dt = {u.control_dt} s: "
            "the certificate would not cover the whole time the command is held"
        )
    if not config.certify_sweep and abs(config.dt - u.control_dt) > 1e-9 * u.control_dt:
        raise ConfigError(
            f"config.dt = {config.dt} s differs from the env's control_dt = {u.control_dt} s and only the end "
            "pose is certified (certify_sweep=False): the pose reached after control_dt would not be"
        )
    if config.dim != u.robot.dim:
        raise ConfigError(f"config is {config.dim}D but the env's robot is {u.robot.dim}D")
    v_high, w_high = (min(high[0], high[1]), high[2]) if config.dim == 2 else (high[3:].min(), high[:3].min())
    if config.v_max > v_high * (1 + 1e-9) or config.omega_max > w_high * (1 + 1e-9):
        raise ConfigError(
            f"config limits (v_max={config.v_max}, omega_max={config.omega_max}) exceed the action bounds {high}: "
            "the env would clip certified commands"
        )


class VectorSafetyFilter(VectorWrapper):
    """:class:`SafetyFilter` for a Gymnasium 1.x vector env: the ``(N, 3)`` batch of proposed
    twists is projected into the certified safe sets of the ``N`` current free regions in one
    batched call (:meth:`sos_safety.ActionCertifier.certify_batch`: every proposal whose own
    motion is certified passes unchanged after the independent geometric check, the others get
    the SOS program's command from one vectorized solve), with the semantics of
    :class:`SafetyFilter` per sub-environment.

    The sub-environments must implement :class:`SafetyFilterEnv`: ``robot`` and ``control_dt``
    (and the optional ``command_horizon``, ``command_margin``, ``faults``) are read with
    ``env.get_attr`` from the first sub-environment (``control_dt`` must be the same for all;
    pass ``robot`` to override the shape), the action bounds from ``env.single_action_space``.
    The free regions come from the vector infos: ``infos["free_region"]``, a length-``N``
    object array of :class:`Polytope` in the body frames, as ``SyncVectorEnv`` and
    ``AsyncVectorEnv`` batch the sub-environments' ``info["free_region"]``.

    Autoreset: ``"next_step"`` (Gymnasium's default) and ``"disabled"`` are supported. In the
    step after a sub-environment's episode ended, the vector env ignores its action and resets
    it: the filter sends it the zero twist, adds no filter keys for it (as a reset adds none),
    zeroes its counts and takes its new episode's region from those infos.

    ``infos`` gains the keys of :class:`SafetyFilter` (``filter_active``, ``filter_correction``,
    ``certified``, ``solve_time``, ``filter_status``, ``proposed_action``, ``filtered_action``,
    ``filter_interventions``, ``filter_failures``, ``filter_uncertified``), batched the way the
    vector env batches info (an array per key and a ``"_key"`` mask), so that they equal those of
    ``N`` :class:`SafetyFilter` envs in a ``SyncVectorEnv``; ``solve_time`` is the batch's wall
    time divided by the number of filtered proposals. :attr:`last_results` holds the step's
    :class:`~sos_safety.action_filter.FilterResult` per sub-environment (``None`` where reset).

    Raises:
        ConfigError: a sub-environment does not implement the protocol, the action space is not
            a symmetric finite ``Box(3)``, the infos lack ``free_region``, the autoreset mode is
            ``"same_step"``, or the config does not match the env.
        InputError: the actions are not ``(N, 3)`` finite numbers.
    """

    def __init__(
        self,
        env: VectorEnv,
        robot: Shape | None = None,
        config: ControllerConfig | None = None,
        *,
        pass_through: bool = True,
    ):
        super().__init__(env)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        mode = AutoresetMode(mode) if not isinstance(mode, AutoresetMode) else mode
        if mode == AutoresetMode.SAME_STEP:
            raise ConfigError(
                'VectorSafetyFilter supports autoreset_mode "next_step" and "disabled", not "same_step" '
                "(its infos mix the ended and the new episode)"
            )
        self.autoreset_mode = mode
        spec = _SubEnvSpec(env)
        _check_protocol(spec)
        robot = spec.robot if robot is None else robot
        config = config_for_env(spec) if config is None else config
        space = env.single_action_space
        _check_config(config, spec, np.asarray(space.high, dtype=float))
        self.certifier = ActionCertifier(robot, config, pass_through=pass_through, low=space.low, high=space.high)
        self.execution = execution_model_for_env(spec)
        n = env.num_envs
        self._regions: list[Polytope] | None = None
        self._in_flight: list[tuple] = [()] * n
        self._resetting = np.zeros(n, dtype=bool)
        self.last_results: list[FilterResult | None] = [None] * n
        self._counts = {key: np.zeros(n, dtype=int) for key in _COUNT_KEYS}

    @property
    def config(self) -> ControllerConfig:
        return self.certifier.config

    def _take_regions(self, infos: dict, fresh: np.ndarray) -> None:
        """The latest region of every sub-environment; ``fresh`` marks those whose infos must carry
        one (all of them: each step or reset returns ``free_region``)."""
        n = self.num_envs
        regions = infos.get("free_region") if isinstance(infos, dict) else None
        mask = infos.get("_free_region", np.ones(n, dtype=bool)) if isinstance(infos, dict) else None
        bad = []
        new = list(self._regions) if self._regions is not None else [None] * n
        in_flight = infos.get("commands_in_flight") if isinstance(infos, dict) else None
        in_flight_mask = infos.get("_commands_in_flight") if isinstance(infos, dict) else None
        for k in range(n):
            if not fresh[k]:
                continue
            region = regions[k] if regions is not None and len(regions) == n and mask[k] else None
            if not isinstance(region, Polytope):
                bad.append(k)
                continue
            new[k] = region
            has = in_flight is not None and (in_flight_mask is None or in_flight_mask[k])
            self._in_flight[k] = tuple(in_flight[k]) if has else ()
        if bad:
            raise ConfigError(
                "VectorSafetyFilter needs infos['free_region'] (a sos_safety.Polytope per sub-environment, in its "
                f"body frame) from reset() and step(); sub-environments {bad} returned none"
            )
        self._regions = new

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        n = self.num_envs
        # read before the call: SyncVectorEnv pops "reset_mask" from the options it is given
        mask = options.get("reset_mask") if isinstance(options, dict) else None
        obs, infos = self.env.reset(seed=seed, options=options)
        fresh = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._take_regions(infos, fresh)
        for counts in self._counts.values():
            counts[fresh] = 0
        self._resetting[fresh] = False
        for k in np.flatnonzero(fresh):
            self.last_results[k] = None
        return obs, infos

    def actions(self, actions) -> np.ndarray:
        """The certified twists ``(N, 3)`` for ``actions`` in the current free regions (float64, as
        certified); sub-environments that this step resets get the zero twist."""
        if self._regions is None:
            raise gym.error.ResetNeeded("call reset() before step(): the filter needs the first free regions")
        n = self.num_envs
        try:
            a = np.array(actions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(f"actions must be numeric with shape ({n}, 3), got {actions!r}") from exc
        if a.shape != (n, 3):
            raise InputError(f"actions must have shape ({n}, 3), (v_x, v_y, omega_z) per sub-env, got {a.shape}")
        live = np.flatnonzero(~self._resetting)
        regions = [self._regions[k] for k in live]
        if not self.execution.trivial:
            # Per sub-environment, as SafetyFilter.action: from where the robot will be when the
            # command takes effect, against every motion the twist error allows.
            regions = [
                self.execution.certification_frame(r, self._in_flight[k])[0] for r, k in zip(regions, live, strict=True)
            ]
        results = self.certifier.certify_batch(regions, a[live]) if len(live) else []
        safe = np.zeros((n, 3))
        self.last_results = [None] * n
        for k, result in zip(live.tolist(), results, strict=True):
            safe[k] = result.action
            self.last_results[k] = result
        return safe

    def step(self, actions):
        resetting = self._resetting.copy()
        safe = self.actions(actions)
        obs, rewards, terminations, truncations, infos = self.env.step(safe)
        infos = dict(infos)
        for k in range(self.num_envs):
            result = self.last_results[k]
            if resetting[k] or result is None:
                for counts in self._counts.values():
                    counts[k] = 0
                continue
            self._counts["filter_interventions"][k] += int(result.active)
            self._counts["filter_failures"][k] += int(result.failed)
            self._counts["filter_uncertified"][k] += int(not result.certified)
            infos = self._add_info(
                infos,
                {
                    "filter_active": result.active,
                    "filter_correction": result.correction,
                    "certified": result.certified,
                    "solve_time": result.solve_time,
                    "filter_status": result.status,
                    "proposed_action": result.proposed,
                    "filtered_action": result.action,
                    **{key: int(counts[k]) for key, counts in self._counts.items()},
                },
                k,
            )
        self._take_regions(infos, np.ones(self.num_envs, dtype=bool))
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._resetting = np.logical_or(terminations, truncations)
        return obs, rewards, terminations, truncations, infos


_COUNT_KEYS = ("filter_interventions", "filter_failures", "filter_uncertified")
