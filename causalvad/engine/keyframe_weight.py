"""Key-frame weighting: the observational de-confounder of Wen et al. (2020, 2021).

A copycat planner predicts the expert's next action from its own past; it fails exactly on the
frames where the expert's action *changes* (the onsets a cause triggers). Wen et al. weight each
frame's imitation loss by how badly such a history-only predictor does there. Ours takes the
simplest history-only predictor, "keep the current action", so a frame's *action change* is

    e = sqrt((a_future - a_now)^2 + (s_1 * (w_future - w_now))^2)          (m/s^2)

a_now, w_now: the ego status' longitudinal acceleration (ay, m/s^2) and yaw rate (rad/s);
a_future: (s_2 - s_1) / dt from the expert future's first two step speeds s_k = |p_k - p_(k-1)| / dt
(p_0 the origin, dt = 0.5 s); w_future: the heading change between those two steps over dt (0 when
the ego barely moves, s_1 < 0.5 m/s); frames whose first two future steps are not valid get e = 0.
It needs only observational data (the logged past and future), so it works on nuScenes too.

The weight of frame i in a batch is  w_i = 1 + strength * min(e_i / scale, cap), divided by the
batch's mean weight so the imitation loss keeps its scale and the learning rate its meaning
(``train.keyframe_weight`` = strength, 0 = off; ``train.keyframe_scale`` m/s^2;
``train.keyframe_cap``). The weights come from the true ego status, before any ego dropout, and
weigh the imitation term only; the constraint terms and the val loss are unweighted.

Imports: torch only.
"""

from __future__ import annotations

import math

import torch

STEP_S = 0.5  # the sample contract's future step
MIN_SPEED = 0.5  # m/s: below it a step's heading is noise


def action_change(ego_status: torch.Tensor, ego_future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """ego_status (B,5) vx, vy, ax, ay, yaw rate; ego_future (B,T,2) m; mask (B,T) -> (B,) m/s^2."""
    p1, p2 = ego_future[:, 0], ego_future[:, 1]
    seg1, seg2 = p1, p2 - p1
    s1, s2 = seg1.norm(dim=-1) / STEP_S, seg2.norm(dim=-1) / STEP_S
    accel = (s2 - s1) / STEP_S
    turn = torch.atan2(seg2[:, 1], seg2[:, 0]) - torch.atan2(seg1[:, 1], seg1[:, 0])
    turn = torch.remainder(turn + math.pi, 2 * math.pi) - math.pi
    moving = (s1 >= MIN_SPEED) & (s2 >= MIN_SPEED)
    yaw_rate = torch.where(moving, turn / STEP_S, torch.zeros_like(turn))
    lateral = s1 * (yaw_rate - torch.where(moving, ego_status[:, 4], torch.zeros_like(turn)))
    change = torch.sqrt((accel - ego_status[:, 3]) ** 2 + lateral ** 2)
    return torch.where(mask[:, 0] & mask[:, 1], change, torch.zeros_like(change))


def keyframe_weights(ego_status: torch.Tensor, ego_future: torch.Tensor, mask: torch.Tensor, strength: float,
                     scale: float = 1.0, cap: float = 5.0) -> torch.Tensor:
    """(B,) the imitation weight of each frame (see the module doc); mean 1 over the batch."""
    change = action_change(ego_status.float(), ego_future.float(), mask.bool())
    weight = 1.0 + strength * torch.clamp(change / scale, max=cap)
    return weight / weight.mean()
