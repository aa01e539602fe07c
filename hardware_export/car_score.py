"""The simulator's outcome rule applied to a logged car run: collision distance, rewards, done, J.

Why: a hardware failure rate is comparable with the predicted one only when a run is scored as
the simulation scores it (envs.highway.task.rollout), with the bundle's recorded geometry.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from hardware_export.car_log import LogError, LoggedRun
from hardware_export.parquet import BundleError

TIME_TOLERANCE_S = 1e-6    # a logged time this close to a step's time covers the step


def rule_config(rule: Mapping[str, Any]):
    """envs.highway.task's HighwayConfig of the rule's task with the bundle's recorded geometry,
    reward, done and cost numbers; BundleError where the code cannot rebuild the rule."""
    from envs.highway.task import _config

    try:
        base = _config(rule["task"])
        cfg = dataclasses.replace(
            base, horizon=int(rule["horizon_steps"]), car_scale=float(rule["car_scale"]),
            collision_z=float(rule["corner_height_m"]), sdf_sharpness=float(rule["sdf_sharpness"]),
            wall_y=tuple(rule["walls"]["y_m"]), wall_half=tuple(rule["walls"]["half_size_m"]),
            wall_rounding=float(rule["walls"]["rounding_m"]),
            speed_reward=float(rule["speed_reward"]), penalty=float(rule["collision_penalty"]),
            collision_sharpness=float(rule["collision_sharpness"]),
            softmin_sharpness=float(rule["softmin_sharpness"]), x_done=float(rule["x_done_m"]),
            failure_level=float(rule["failure_level"]))
    except (KeyError, TypeError, ValueError) as err:
        raise BundleError(f"outcome rule: cannot read it ({type(err).__name__}: {err})") from None
    checks = {"dt_s": (cfg.car.dt, rule["dt_s"]), "car_length_m": (cfg.car_length, rule["car_length_m"]),
              "car_width_m": (cfg.car_width, rule["car_width_m"]),
              "other_cars": (len(cfg.others_init), rule["other_cars"])}
    for name, (code, recorded) in checks.items():
        if not np.isclose(float(code), float(recorded), rtol=1e-9, atol=1e-12):
            raise BundleError(f"outcome rule: {name} is {recorded}, but this code's "
                              f"{rule['task']} has {code}: score with the code the bundle was "
                              "written with")
    return cfg


class OutcomeScorer:
    """Scores logged runs of one bundle: one compiled collision check for every run."""

    def __init__(self, rule: Mapping[str, Any]):
        import jax

        from envs.highway.task import collision

        self.cfg = rule_config(rule)
        cfg = self.cfg
        self.dt, self.steps = float(cfg.car.dt), int(cfg.horizon)
        self._distance = jax.jit(jax.vmap(lambda ego, others: collision(cfg, ego, others)))

    def states(self, run: LoggedRun) -> tuple[np.ndarray, np.ndarray, int]:
        """The run's ego (T + 1, 3) and other cars' (T + 1, n, 3) poses at t = k dt, and how
        many of those steps the log covers (poses past that are held at the last sample)."""
        if run.t[0] > TIME_TOLERANCE_S:
            raise LogError(run.path, run.first_line, f"scenario {run.scenario} policy {run.policy}: "
                           f"the run starts at t = {run.t[0]:g} s; it needs a sample at t <= 0 "
                           "(the policy's first action)")
        grid = self.dt * np.arange(self.steps + 1)
        covered = int(np.sum(grid <= run.t[-1] + TIME_TOLERANCE_S))
        flat = np.concatenate([run.ego[:, None], run.others], axis=1)        # (K, 1 + n, 3)
        flat[..., 2] = np.unwrap(flat[..., 2], axis=0)
        cols = flat.reshape(len(run.t), -1)
        resampled = np.stack([np.interp(grid, run.t, cols[:, j]) for j in range(cols.shape[1])],
                             axis=-1).reshape(len(grid), -1, 3)
        return resampled[:, 0], resampled[:, 1:], covered

    def score(self, run: LoggedRun) -> dict[str, Any]:
        """The run's outcome by the simulator's rule: cost J, failure (J > J*), collided, first
        collision time, closest distance and final position (until the run is done)."""
        cfg = self.cfg
        ego, others, covered = self.states(run)
        if others.shape[1] != len(cfg.others_init):
            raise LogError(run.path, run.first_line, f"{others.shape[1]} other cars, the bundle "
                           f"has {len(cfg.others_init)}")
        d = np.asarray(self._distance(np.asarray(ego[1:], np.float32),
                                      np.asarray(others[1:], np.float32)), np.float64)  # (T,)
        rewards = np.zeros(self.steps)
        done_step = None
        for k in range(1, self.steps + 1):
            if k >= covered:
                raise LogError(run.path, run.last_line, f"scenario {run.scenario} policy "
                               f"{run.policy}: the log ends at t = {run.t[-1]:g} s, before the "
                               f"run is done (no collision, x not past {cfg.x_done} m) and before "
                               f"the horizon {self.steps * self.dt:g} s")
            speed = cfg.speed_reward * (ego[k, 0] - ego[k - 1, 0]) / self.dt
            rewards[k - 1] = speed - cfg.penalty / (1.0 + np.exp(cfg.collision_sharpness * d[k - 1]))
            if d[k - 1] < 0.0 or ego[k, 0] > cfg.x_done:
                done_step = k
                break
        last = done_step or self.steps
        s = cfg.softmin_sharpness
        z = -s * rewards
        cost = float((z.max() + np.log(np.sum(np.exp(z - z.max())))) / s)
        hits = np.flatnonzero(d[:last] < 0.0)
        return {"scenario": run.scenario, "policy": run.policy, "log": run.path,
                "lines": [run.first_line, run.last_line], "cost": cost,
                "failure": bool(cost > cfg.failure_level), "collided": bool(hits.size),
                "collision_time_s": float((hits[0] + 1) * self.dt) if hits.size else None,
                "min_distance_m": float(d[:last].min()), "done_time_s": float(last * self.dt),
                "final_x_m": float(ego[last, 0]), "final_y_m": float(ego[last, 1])}
