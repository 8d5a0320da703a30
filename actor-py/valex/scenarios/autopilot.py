"""The roundabout expert: an autopilot that reads the simulator's state, as CARLA's autopilot did
for the paper's demonstrations (docs/design.md §6), and emits the agent's own action.

It is privileged (it sees every car's position, speed and route), but its output is exactly what a
policy emits: ``[acceleration / 5, steering / (π/4)]`` saturated to [−1, 1], so its demonstrations
are valid (s, a) pairs for GAIL. Three parts, each from highway-env's own controllers:

- lateral: highway-env's ``steering_control`` (pursuit on the lane centre) along the fixed route
  :data:`~valex.scenarios.roundabout.EGO_ROUTE`, computed on a shadow ``ControlledVehicle`` put
  at the ego's pose. Its heading time constant is 0.3 s, not highway-env's 0.2 s: each command
  is held 0.2 s (3 frames) here, and 0.2 s went off-road ~1 % of the time in the prototype. Below
  3 m/s the law divides by a near-zero speed and saturates, so it sees at least 3 m/s.
- longitudinal: IDM towards 9 m/s behind the nearest car ahead on the route.
- yield (unless ``yield_=False``, the "no-yield" baseline that shows the task needs interaction):
  before the merge, a car on the ring that would reach the merge point within 80 m and less than
  ``gap_s`` seconds after the ego could clear it puts a virtual stopped car at the merge point.

highway-env's IDM may brake at −6 m/s² and its steering law clips at π/3, both beyond the action
box: they are saturated to the box before scaling, never rescaled.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle

from .roundabout import ACC_MAX, EGO_ROUTE, MERGE_ROAD, STEER_MAX, ring_upstream

ROUTE_MERGE = EGO_ROUTE.index((*MERGE_ROAD, 1))  # first ring lane of the route


class _Shadow(ControlledVehicle):
    """A ControlledVehicle used only for its steering law, with a slower heading loop."""

    TAU_HEADING = 0.3
    KP_HEADING = 1 / TAU_HEADING
    TAU_PURSUIT = 0.5 * TAU_HEADING

    def on_state_update(self) -> None:
        pass


class Autopilot:
    """``action = autopilot(env)`` for a roundabout env (any wrapper of one). Keeps the ego's
    progress along the route between calls; a new episode (new ego) restarts it."""

    COMFORT_ACC, DELTA, D0, TIME_GAP = 3.0, 4.0, 10.0, 1.5  # IDM, as highway-env's IDMVehicle
    MIN_STEER_SPEED = 3.0
    BRAKE = 4.0  # m/s², comfortable braking for the commit test

    def __init__(
        self,
        yield_: bool = True,
        target_speed: float = 9.0,
        look_upstream: float = 80.0,
        gap_s: float = 1.5,
        clear_m: float = 8.0,
        stop_m: float = 5.0,
        start_acc: float = 2.5,
    ):
        self.yield_ = yield_
        self.target_speed, self.look_upstream, self.gap_s, self.clear_m = target_speed, look_upstream, gap_s, clear_m
        self.stop_m, self.start_acc = stop_m, start_acc
        self._ego = None

    def _start(self, env) -> None:
        self._ego = env.ego
        self._lanes = [env.network.get_lane(i) for i in EGO_ROUTE]
        self._start_s = np.concatenate([[0.0], np.cumsum([lane.length for lane in self._lanes])])
        self._idx, self._committed = 0, False
        self._shadow = _Shadow(
            env.road, env.ego.position.copy(), env.ego.heading, env.ego.speed, target_lane_index=EGO_ROUTE[0]
        )

    def __call__(self, env) -> np.ndarray:
        env = env.unwrapped
        ego = env.ego
        if ego is not self._ego:
            self._start(env)
        lanes = self._lanes
        # Progress along the route: move on once past a lane's end (highway-env's after_end).
        s = lanes[self._idx].local_coordinates(ego.position)[0]
        while self._idx + 1 < len(lanes) and s > lanes[self._idx].length - 2.5:
            self._idx += 1
            s = lanes[self._idx].local_coordinates(ego.position)[0]
        route_s = self._start_s[self._idx] + s

        sh = self._shadow
        sh.road, sh.position, sh.heading = env.road, ego.position, ego.heading
        sh.speed = max(ego.speed, self.MIN_STEER_SPEED)
        steering = sh.steering_control(EGO_ROUTE[self._idx])

        acc = self.COMFORT_ACC * (1.0 - (ego.speed / self.target_speed) ** self.DELTA)
        lead_gap, lead_speed = self._leader(env, route_s)
        if lead_gap is not None:
            acc -= self.COMFORT_ACC * (self._desired_gap(ego.speed, lead_speed) / max(lead_gap, 0.1)) ** 2
        merge_s = self._start_s[ROUTE_MERGE]
        to_merge = merge_s - route_s
        # Once it could no longer stop comfortably before the stop point, it goes: braking then
        # would leave it standing in the ring.
        if not self._committed and ego.speed > 1.0 and to_merge - self.stop_m + 1.0 < ego.speed**2 / (2 * self.BRAKE):
            self._committed = True
        if self.yield_ and not self._committed and to_merge > 0 and self._must_yield(env, to_merge):
            gap = self._desired_gap(ego.speed, 0.0) - self.D0 + self.stop_m
            acc -= self.COMFORT_ACC * (gap / max(merge_s - route_s, 0.1)) ** 2
        return np.array(
            [min(max(acc, -ACC_MAX), ACC_MAX) / ACC_MAX, min(max(steering, -STEER_MAX), STEER_MAX) / STEER_MAX],
            np.float32,
        )

    def _desired_gap(self, v: float, v_lead: float) -> float:
        return self.D0 + v * self.TIME_GAP + v * (v - v_lead) / (2 * math.sqrt(self.COMFORT_ACC * 5.0))

    def _leader(self, env, route_s: float):
        """Gap (centre to centre, along the route) and speed of the nearest car ahead on the next
        three route lanes, or ``(None, None)``."""
        best = None
        for car in env.cars:
            for j in range(self._idx, min(self._idx + 3, len(self._lanes))):
                lane = self._lanes[j]
                s, lat = lane.local_coordinates(car.position)
                if abs(lat) <= lane.width / 2 + 1.0 and -5.0 <= s < lane.length + 5.0:
                    gap = self._start_s[j] + s - route_s
                    if gap > 0 and (best is None or gap < best[0]):
                        along = math.cos(car.heading - env.ego.heading)
                        best = (gap, car.speed * along)
                    break
        return best if best is not None else (None, None)

    def _must_yield(self, env, to_merge: float) -> bool:
        """A ring car bound through the merge could reach it before the ego is ``clear_m`` past
        it plus ``gap_s`` seconds (time to clear: from the current speed at 2 m/s², at most
        ``target_speed``)."""
        ego = env.ego
        t_clear = _travel_time(to_merge + self.clear_m, ego.speed, self.start_acc, self.target_speed)
        for car in env.cars:
            if car.lane_index[:2] == MERGE_ROAD or not any(r[:2] == MERGE_ROAD for r in car.route or ()):
                continue  # past the merge (the leader rule handles it) or leaving before it
            up = ring_upstream(float(car.position[0]), float(car.position[1]))
            if -5.0 < up < self.look_upstream and up / max(car.speed, 0.5) < t_clear + self.gap_s:
                return True
        return False


def _travel_time(distance: float, v: float, acc: float, v_max: float) -> float:
    """Seconds to cover ``distance`` from speed ``v`` accelerating at ``acc`` up to ``v_max``."""
    v = max(v, 0.0)
    t_up = max(v_max - v, 0.0) / acc
    d_up = v * t_up + 0.5 * acc * t_up**2
    if distance <= d_up:
        return (-v + math.sqrt(v * v + 2 * acc * distance)) / acc
    return t_up + (distance - d_up) / v_max
