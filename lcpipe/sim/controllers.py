"""Lateral controllers behind one interface: a batch of agent fields in, yaw accelerations out.

Every controller — the baselines here and the learned quadratic-Q policy — implements
:class:`Policy`: ``act(fields)`` takes the raw per-agent fields the simulator logs (see
``lcpipe.observation.AGENT_STATE_FIELDS``, plus ``episode_id``) as arrays of equal length and
returns the yaw acceleration [rad/s²] for each agent.

Baselines (cascade, outer to inner):
1. lateral offset → lateral velocity:  v_lat,ref = ḋ_ref + k_d·(d_ref − d), capped at v_lat,max;
2. lateral velocity → heading:         θ_ref = asin(v_lat,ref / v);
3. heading → yaw rate:                 ω_ref = ω_road + k_θ·(θ_ref − θ), the correction capped so
                                       that v·|ω_ref − ω_road| ≤ a_lat,max;
4. yaw rate → yaw acceleration:        a_yaw = k_ω·(ω_ref − ω), clipped to ±a_yaw,max;
with ω_road = κ·v the yaw rate that follows the road. ``pd`` regulates straight to the target
centre (d_ref = target, ḋ_ref = 0); ``quintic`` tracks the minimum-jerk quintic polynomial
d_ref(τ) = d0 + (d_T − d0)·(10τ³ − 15τ⁴ + 6τ⁵), τ = t/T, with its derivative as feed-forward.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np

from lcpipe.config import BehaviourConfig, ControllerConfig
from lcpipe.sim.arrays import clamp


class Policy(Protocol):
    """A lateral controller for a batch of lane-changing agents."""

    name: str

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        """Yaw acceleration [rad/s²] for each agent."""
        ...


def cascade_yaw_accel(
    fields: Mapping[str, np.ndarray],
    lateral_speed_ref_mps: np.ndarray,
    cfg: ControllerConfig,
    yaw_accel_max_radps2: float,
    lateral_accel_ff_mps2: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Stages 2–4 of the cascade (module docstring): lateral velocity reference → yaw accel.

    A reference trajectory also feeds its lateral acceleration forward: θ̇_ref ≈ ÿ_ref/v is added
    to the yaw-rate reference. (Its jerk is not fed forward: the quintic's jerk steps at both
    ends, and the yaw-rate loop follows well without it.)"""
    v = np.maximum(fields["speed_mps"], 1.0)
    v_lat = clamp(lateral_speed_ref_mps, -cfg.lateral_speed_max_mps, cfg.lateral_speed_max_mps)
    heading_ref = np.arcsin(clamp(v_lat / v, -0.5, 0.5))
    rate_cap = cfg.lateral_accel_max_mps2 / v
    correction = clamp(
        lateral_accel_ff_mps2 / v + cfg.heading_gain_per_s * (heading_ref - fields["heading_rad"]),
        -rate_cap,
        rate_cap,
    )
    yaw_rate_ref = fields["curvature_1pm"] * v + correction
    accel = cfg.yaw_rate_gain_per_s * (yaw_rate_ref - fields["yaw_rate_radps"])
    return clamp(accel, -yaw_accel_max_radps2, yaw_accel_max_radps2)


class PDController:
    """Cascaded PD regulation of lateral offset and heading to the target-lane centre."""

    name = "pd"

    def __init__(self, cfg: ControllerConfig, yaw_accel_max_radps2: float) -> None:
        self.cfg = cfg
        self.yaw_accel_max_radps2 = yaw_accel_max_radps2

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        v_lat_ref = self.cfg.lateral_gain_per_s * fields["lateral_deviation_m"]
        return cascade_yaw_accel(fields, v_lat_ref, self.cfg, self.yaw_accel_max_radps2)


def quintic_deviation(
    initial_deviation_m: np.ndarray, elapsed_s: np.ndarray, duration_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference lateral deviation e_ref(t) and its first two time derivatives.

    e_ref = e0·(1 − p(τ)), p(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = clip(t/T, 0, 1): zero lateral velocity
    and acceleration at both ends (minimum jerk); the derivatives are zero after T.
    """
    tau = clamp(elapsed_s / duration_s, 0.0, 1.0)
    running = (elapsed_s < duration_s).astype(np.float64)
    p = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    dp = 30.0 * tau**2 * (1.0 - tau) ** 2
    ddp = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    scale = -initial_deviation_m * running
    return initial_deviation_m * (1.0 - p), scale * dp / duration_s, scale * ddp / duration_s**2


class QuinticController:
    """Tracks a quintic-polynomial lane-change trajectory with the cascade as feedback."""

    name = "quintic"

    def __init__(self, cfg: ControllerConfig, yaw_accel_max_radps2: float) -> None:
        self.cfg = cfg
        self.yaw_accel_max_radps2 = yaw_accel_max_radps2

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        e_ref, e_rate, e_accel = quintic_deviation(
            fields["initial_lateral_deviation_m"], fields["elapsed_s"], self.cfg.quintic_duration_s
        )
        # d = target − e: the reference's lateral velocity and acceleration are −ė and −ë.
        v_lat_ref = -e_rate + self.cfg.lateral_gain_per_s * (fields["lateral_deviation_m"] - e_ref)
        return cascade_yaw_accel(fields, v_lat_ref, self.cfg, self.yaw_accel_max_radps2, -e_accel)


class ExplorationPolicy:
    """Adds exploration noise to a policy's action, clipped to the action bounds.

    ``gaussian``: a + σ·ε each step. ``ou``: Ornstein–Uhlenbeck noise per episode,
    x ← x − θ·x·dt + σ·√(2θ·dt)·ε (stationary std σ), started at 0 for every new episode.
    """

    def __init__(
        self,
        base: Policy,
        kind: str,
        std_radps2: float,
        yaw_accel_max_radps2: float,
        rng: np.random.Generator,
        *,
        dt_s: float = 0.1,
        ou_theta_per_s: float = 1.0,
    ) -> None:
        if kind not in ("gaussian", "ou"):
            raise ValueError(f"unknown noise kind {kind!r} (use 'gaussian' or 'ou')")
        self.base = base
        self.kind = kind
        self.std_radps2 = std_radps2
        self.yaw_accel_max_radps2 = yaw_accel_max_radps2
        self.rng = rng
        self.dt_s = dt_s
        self.ou_theta_per_s = ou_theta_per_s
        self.name = f"{base.name}+{kind}({std_radps2:g})"
        self._ou_ids = np.zeros(0, dtype=np.int64)
        self._ou_state = np.zeros(0)

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        action = self.base.act(fields)
        eps = self.rng.standard_normal(len(action))
        if self.kind == "gaussian":
            noise = self.std_radps2 * eps
        else:
            noise = self._ou_step(np.asarray(fields["episode_id"], dtype=np.int64), eps)
        return clamp(action + noise, -self.yaw_accel_max_radps2, self.yaw_accel_max_radps2)

    def _ou_step(self, episode_id: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """Advance each episode's noise state (a new episode starts at 0); keep only these."""
        prev = np.zeros(len(episode_id))
        if len(self._ou_ids):
            pos = np.minimum(np.searchsorted(self._ou_ids, episode_id), len(self._ou_ids) - 1)
            known = self._ou_ids[pos] == episode_id
            prev[known] = self._ou_state[pos[known]]
        theta_dt = self.ou_theta_per_s * self.dt_s
        state = prev * (1.0 - theta_dt) + self.std_radps2 * np.sqrt(2.0 * theta_dt) * eps
        order = np.argsort(episode_id)
        self._ou_ids, self._ou_state = episode_id[order], state[order]
        return state


def make_policy(
    behaviour: BehaviourConfig,
    controller: ControllerConfig,
    yaw_accel_max_radps2: float,
    rng: np.random.Generator,
    dt_s: float,
    learned: Policy | None = None,
) -> Policy:
    """The behaviour policy a config names (a baseline or ``learned``), with its noise wrapper."""
    if learned is not None:
        base: Policy = learned
    elif behaviour.policy == "pd":
        base = PDController(controller, yaw_accel_max_radps2)
    elif behaviour.policy == "quintic":
        base = QuinticController(controller, yaw_accel_max_radps2)
    else:
        raise ValueError(f"behaviour.policy {behaviour.policy!r} needs a loaded checkpoint")
    if behaviour.noise == "none" or behaviour.noise_std_radps2 == 0.0:
        return base
    return ExplorationPolicy(
        base,
        behaviour.noise,
        behaviour.noise_std_radps2,
        yaw_accel_max_radps2,
        rng,
        dt_s=dt_s,
        ou_theta_per_s=behaviour.ou_theta_per_s,
    )
