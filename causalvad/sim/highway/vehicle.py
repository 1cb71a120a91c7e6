"""The ego inside highway-env.

Control choice: we *set highway-env's ego state from our bicycle model* rather than feeding
acceleration/steering to its ``ContinuousAction``. ``PlannedVehicle`` is a highway-env
``Vehicle`` whose ``step(dt)`` runs ``sim.controller.PlanTracker`` (pure pursuit + speed loop)
on ``sim.controller.bicycle_step`` (wheelbase 2.7 m, steering +-0.6 rad, no reversing) and
writes the result back as highway-env's position (box centre), heading and speed. Why:
  * the ego is the one the planners were trained and closed-loop tested with (same dynamics,
    same controller, same box: ``EGO_LENGTH`` x ``EGO_WIDTH``), so what changes zero-shot is the
    world around it (roads, traffic, rules), not the car;
  * highway-env's kinematic ``Vehicle`` has another steering geometry (slip angle about the
    centre, L/2 = 2.5 m) and reverses under braking (``MIN_SPEED`` = -40 m/s), and its
    ``ContinuousAction`` holds an action for a whole policy period; our controller's gains
    would not hold there;
  * everything else stays highway-env's: its step loop, the other vehicles' IDM/MOBIL reacting to
    the ego (it is in ``road.vehicles``), its junction rules and its collision check
    (``handle_collisions``, which sets ``crashed`` and the ``impact`` push we apply).

The reference expert is highway-env's own ``IDMVehicle`` (IDM car following + MOBIL lane
changes + route following, the behaviour of its traffic) put in the ego's place, on the same
route and with the same box.
"""

from __future__ import annotations

import numpy as np

from causalvad.sim.controller import EgoState, PlanTracker, bicycle_step
from causalvad.sim.highway.frames import ego_centre_hw, ego_origin
from causalvad.world.expert import EGO_LENGTH, EGO_WIDTH, WHEELBASE


def _set_box(vehicle) -> None:
    vehicle.LENGTH, vehicle.WIDTH = EGO_LENGTH, EGO_WIDTH
    vehicle.diagonal = float(np.hypot(EGO_LENGTH, EGO_WIDTH))


def hw_steering(steer: float, length: float) -> float:
    """Our front-wheel angle (rad, G frame: > 0 turns left) -> highway-env's steering of the
    same path curvature (its frame is mirrored: > 0 turns right; its yaw rate is v sin(beta)/(L/2))."""
    curvature = -np.tan(steer) / WHEELBASE
    beta = np.arcsin(np.clip(curvature * length / 2, -1.0, 1.0))
    return float(np.arctan(2 * np.tan(beta)))


def make_planned_vehicle_class():
    """``PlannedVehicle`` (defined lazily: highway-env is an optional extra)."""
    from highway_env.vehicle.kinematics import Vehicle  # optional: highway-env, the [highway] extra

    class PlannedVehicle(Vehicle):
        """highway-env's ego driven by our controller on our bicycle (see the module doc).

        ``state``: our EgoState (G frame: origin = bicycle reference point, yaw, speed m/s,
        accel m/s^2 and yaw rate rad/s last applied); ``set_plan(plan)`` starts tracking a
        (6,2) ego-frame plan (m) from the current state."""

        def __init__(self, road, position, heading: float = 0.0, speed: float = 0.0, route=None):
            super().__init__(road, position, heading, max(0.0, float(speed)))
            _set_box(self)
            xy, yaw = ego_origin(self.position, self.heading)
            self.state = EgoState(float(xy[0]), float(xy[1]), yaw, float(self.speed))
            self.route = list(route) if route else None
            self.tracker = None
            self.plan_time = 0.0

        def set_plan(self, plan: np.ndarray) -> None:
            self.tracker = PlanTracker(plan, self.state)
            self.plan_time = 0.0

        def act(self, action=None) -> None:
            pass  # the plan comes through set_plan; highway-env's road.act() calls this each step

        def step(self, dt: float) -> None:
            if self.crashed:
                accel, steer = -self.state.speed / dt, 0.0  # highway-env stops a crashed vehicle
            elif self.tracker is None:
                accel, steer = 0.0, 0.0
            else:
                accel, steer = self.tracker.control(self.state, self.plan_time, dt)
            self.plan_time += dt
            new = bicycle_step(self.state, accel, steer, dt)
            self.position = ego_centre_hw(new.xy, new.yaw)
            self.heading = -new.yaw
            self.speed = new.speed
            if self.impact is not None:  # highway-env's push apart when a collision is predicted
                self.position = self.position + self.impact
                self.crashed = True
                self.impact = None
                xy, _ = ego_origin(self.position, self.heading)
                new = EgoState(float(xy[0]), float(xy[1]), new.yaw, new.speed, new.accel, new.yaw_rate)
            self.state = new
            self.action = {"acceleration": float(new.accel), "steering": hw_steering(steer, self.LENGTH)}
            self.on_state_update()

        def predict_trajectory_constant_speed(self, times: np.ndarray):
            # highway-env's junction rules predict every vehicle by deep-copying it and stepping
            # the copy; a plain kinematic Vehicle with our current steering stands in (no road).
            ghost = Vehicle(None, self.position.copy(), self.heading, self.speed)
            _set_box(ghost)
            ghost.action = dict(self.action)
            return ghost.predict_trajectory_constant_speed(times)

    return PlannedVehicle


def _swap(env, new) -> None:
    """Put ``new`` in the place of the env's ego (same index in road.vehicles: same update order)."""
    old = env.vehicle
    vehicles = env.road.vehicles
    vehicles[vehicles.index(old)] = new
    env.controlled_vehicles = [new]


def install_planned_ego(env, route_lanes: list):
    """Replace the env's ego (just reset) by a PlannedVehicle at its state -> the new vehicle."""
    cls = make_planned_vehicle_class()
    old = env.vehicle
    route = [route_lanes[0]] + [(a, b, None) for a, b, _ in route_lanes[1:]]
    new = cls(env.road, old.position.copy(), float(old.heading), float(old.speed), route=route)
    _swap(env, new)
    return new


def install_expert_ego(env, route_lanes: list):
    """Replace the env's ego by highway-env's IDMVehicle (IDM + MOBIL) on the same route."""
    from highway_env.vehicle.behavior import IDMVehicle  # optional: highway-env, the [highway] extra

    old = env.vehicle
    route = [route_lanes[0]] + [(a, b, None) for a, b, _ in route_lanes[1:]]
    new = IDMVehicle(env.road, old.position.copy(), heading=float(old.heading), speed=float(old.speed),
                     target_lane_index=tuple(route_lanes[0]), target_speed=float(old.speed), route=route)
    _set_box(new)
    _swap(env, new)
    return new
