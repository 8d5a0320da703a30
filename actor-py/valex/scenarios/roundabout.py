"""The paper's CARLA roundabout scenarios rebuilt on highway-env (docs/design.md §6).

``valex/RoundaboutOneCar-v0`` and ``valex/RoundaboutTwoCars-v0``: the ego enters from the south and
must leave by the north exit while one or two IDM cars circulate on the outer ring lane, spawned
so that they reach the merge about when the ego does — a driver that never yields crashes in a
good share of episodes, so the task needs interaction, not just lane keeping.

What is highway-env's and what is not, and why:

- Reused: the road network of its ``RoundaboutEnv`` (radius 20/24 m two-lane ring, four sine
  entries and exits), the bicycle kinematics of ``Vehicle``, IDM cars and the collision test.
- Not reused: its ``AbstractEnv`` loop, reward, observation and action types. With
  ``ContinuousAction`` its reward tests ``action in [0, 2]`` and raises; a plain ``Vehicle`` ego
  gets no route; its pandas Kinematics observation alone costs about 3× the whole simulation.
- Its pitfalls, handled here: a plain ``Vehicle`` can reverse (min speed −40 m/s) — the ego's
  speed is clamped to [0, 20]; ``Vehicle.on_road`` checks only the closest lane, which near the
  entry is the ring, so legal driving was flagged off-road — the ego is tested against every lane
  at once (:class:`LaneTable`); the south exit runs beside the south entry, so being on a lane is
  not enough — wrong-way driving is its own failure; stock IDM cars can reverse and change lanes
  across the outer lane into each other — :class:`RingCar` clamps speed at 0, never changes lane,
  and looks for its leader only along its own route (stock IDM with connected lanes brakes for
  cars on exit roads it is not taking). Controls are saturated to the action box.

Episode (5 Hz policy on a 15 Hz simulation, 25 s = 125 steps, then truncated):

- action ``Box([-1, 1]^2)``: ``[acceleration / 5 m/s², steering / (π/4) rad]``, clipped to the box.
- observation ``Box(-5, 5, (6 + 6·cars + 8,), float32)``, world frame (x east, y south, as
  highway-env), clipped to ±5::

      ego:         x/100, y/100, vx/20, vy/20, cos h, sin h
      each car i:  (x_i−x)/100, (y_i−y)/100, (vx_i−vx)/20, (vy_i−vy)/20, cos(h_i−h), sin(h_i−h)
      route:       lateral offset/5, sin(h_r−h), cos(h_r−h), 5 m and 15 m waypoints (forward,
                   left)/20, share of the route done

  positions in metres (ring centre at the origin, ego starts near (2, 65)), velocities in m/s,
  cars in spawn order (fixed for the episode). The route block is the ego's kinematics against
  its route (the centre line from the south entry through the outer ring to the north exit:
  nearest point, h_r its heading there), what a CARLA agent's waypoints give it: with world
  coordinates alone a policy must learn the road's shape before it can steer along it. One car:
  20 numbers, two cars: 26.
- reward: +1 success (10 m along the north exit), −1 crash, off-road or wrong-way, else 0.
  Success and the failures terminate; taking another exit terminates with 0 (outcome
  ``wrong_exit``: success is then out of reach, so waiting for the time limit would only cost time).
- info: ``is_success`` (every step, True only on success) and ``outcome`` (``None`` while running,
  else one of :data:`OUTCOMES`).

Speed: no rendering, numpy-free inner loops where numpy's per-call cost dominates, one vectorised
lane query per step for the ego; see bench/perf/roundabout_env.py for the figures.
"""

from __future__ import annotations

import math
import types

import gymnasium as gym
import numpy as np
from highway_env.envs.roundabout_env import RoundaboutEnv as _HighwayRoundabout
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.utils import not_zero
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

SIM_HZ, POLICY_HZ = 15, 5
FRAMES = SIM_HZ // POLICY_HZ
DT = 1.0 / SIM_HZ
MAX_STEPS = 25 * POLICY_HZ
ACC_MAX = 5.0  # m/s² at action 1
STEER_MAX = math.pi / 4  # rad at action 1
POS_SCALE, VEL_SCALE, OBS_CLIP = 100.0, 20.0, 5.0
LAT_SCALE, WAYPOINT_SCALE, WAYPOINTS = 5.0, 20.0, (5.0, 15.0)  # metres
ROUTE_STEP = 0.5  # metres between the route polyline's points
SUCCESS_DISTANCE = 10.0  # metres along the north exit
EGO_MAX_SPEED = 20.0
OUTCOMES = ("success", "crash", "offroad", "wrong_way", "wrong_exit", "timeout")

# The ego's lanes from the south entry to the north exit, through the outer ring lane (the sine
# entry ends beside it, so that is where a driver merges).
EGO_ROUTE = (
    ("ser", "ses", 0),
    ("ses", "se", 0),
    ("se", "ex", 1),
    ("ex", "ee", 1),
    ("ee", "nx", 1),
    ("nx", "nxs", 0),
    ("nxs", "nxr", 0),
)
MERGE_ROAD = ("se", "ex")  # the ring road the entry feeds; the merge point is its start
RING_RADIUS = 24.0  # outer ring lane, where the other cars drive
RING_LENGTH = 2 * math.pi * RING_RADIUS
MERGE_PHASE = math.radians(66.0)  # polar angle of the merge point (highway-env's alpha = 24°)
GOAL_LANES = (("nx", "nxs", 0), ("nxs", "nxr", 0))
OTHER_EXIT_LANES = tuple(
    (a, b, 0) for a, b in (("ex", "exs"), ("exs", "exr"), ("wx", "wxs"), ("wxs", "wxr"), ("sx", "sxs"), ("sxs", "sxr"))
)
NPC_DESTINATIONS = ("exr", "nxr", "wxr")  # every one of them passes the merge first

# Spawn distributions (metres, m/s, seconds): tuned so that the autopilot without its yield rule
# crashes in about 27 % (one car) / 39 % (two cars) of the episodes while the autopilot itself never
# fails (bench/results/roundabout-env.json): the merge needs interaction, and 25 s leave time to wait.
EGO_START = (100.0, 110.0)  # along the 127.5 m straight entry: 34.5–44.5 m before the merge
EGO_SPEED = (6.0, 9.0)
NPC_SPEED = (8.0, 11.0)
NPC_ARRIVAL_OFFSET = (-0.5, 2.5)  # car 1 reaches the merge this long after the ego would
NPC_GAP = (20.0, 40.0)  # along the ring, between neighbouring cars (≥ an IDM gap)
NPC_MAX_UPSTREAM = 75.0  # beyond it a car could leave by the west exit before the merge


def build_network() -> RoadNetwork:
    """highway-env's roundabout road network (its ``RoundaboutEnv._make_road`` needs only a random
    generator and two config keys, given here by a stand-in; the network is deterministic)."""
    host = types.SimpleNamespace(
        np_random=np.random.default_rng(0),
        config={"show_trajectories": False, "neighbour_vehicles_connected_lanes": False},
    )
    _HighwayRoundabout._make_road(host)
    return host.road.network


def ring_upstream(x: float, y: float) -> float:
    """Arc distance along the outer ring from (x, y) forward to the merge point, in
    (−RING_LENGTH/4, 3·RING_LENGTH/4]: positive before the merge, negative just past it."""
    d = RING_RADIUS * ((math.atan2(y, x) - MERGE_PHASE) % (2 * math.pi))
    return d - RING_LENGTH if d > 0.75 * RING_LENGTH else d


class LaneTable:
    """Every lane's local coordinates and heading at one position, in one numpy pass.

    highway-env answers this one lane at a time (≈8 µs each, 32 lanes); the ego needs all of them
    (on-road, wrong-way, success and exit tests) once per step. Formulas as highway-env's
    ``StraightLane``/``SineLane``/``CircularLane.local_coordinates`` and ``on_lane``."""

    def __init__(self, network: RoadNetwork):
        self.index, lanes = [], []
        for _from, to_dict in network.graph.items():
            for _to, ls in to_dict.items():
                for i, lane in enumerate(ls):
                    self.index.append((_from, _to, i))
                    lanes.append(lane)
        self.position_of = {idx: k for k, idx in enumerate(self.index)}
        n = len(lanes)
        self.length = np.array([lane.length for lane in lanes])
        self.half_width = np.array([lane.width / 2 for lane in lanes])
        self.circular = np.array([isinstance(lane, CircularLane) for lane in lanes])
        if not all(isinstance(lane, (CircularLane, StraightLane)) for lane in lanes):
            raise TypeError("LaneTable handles straight, sine and circular lanes only")
        self._c, self._s = np.flatnonzero(self.circular), np.flatnonzero(~self.circular)
        lc, ls_ = [lanes[k] for k in self._c], [lanes[k] for k in self._s]
        self.cx = np.array([lane.center[0] for lane in lc])
        self.cy = np.array([lane.center[1] for lane in lc])
        self.radius = np.array([lane.radius for lane in lc])
        self.phase0 = np.array([lane.start_phase for lane in lc])
        self.cdir = np.array([float(lane.direction) for lane in lc])
        self.sx = np.array([lane.start[0] for lane in ls_])
        self.sy = np.array([lane.start[1] for lane in ls_])
        self.ux = np.array([lane.direction[0] for lane in ls_])
        self.uy = np.array([lane.direction[1] for lane in ls_])
        self.h0 = np.array([lane.heading for lane in ls_])
        self.amp = np.array([lane.amplitude if isinstance(lane, SineLane) else 0.0 for lane in ls_])
        self.puls = np.array([lane.pulsation if isinstance(lane, SineLane) else 0.0 for lane in ls_])
        self.phase = np.array([lane.phase if isinstance(lane, SineLane) else 0.0 for lane in ls_])
        self._long, self._lat, self._head = (np.empty(n) for _ in range(3))  # reused by query

    def query(self, x: float, y: float):
        """``(longitudinal, lateral, lane heading)`` arrays over all lanes, in ``self.index`` order."""
        long, lat, head = self._long, self._lat, self._head
        dx, dy = x - self.sx, y - self.sy
        s = dx * self.ux + dy * self.uy
        arg = self.puls * s + self.phase
        long[self._s] = s
        lat[self._s] = dy * self.ux - dx * self.uy - self.amp * np.sin(arg)
        head[self._s] = self.h0 + np.arctan(self.amp * self.puls * np.cos(arg))
        dx, dy = x - self.cx, y - self.cy
        phi = self.phase0 + (np.arctan2(dy, dx) - self.phase0 + np.pi) % (2 * np.pi) - np.pi
        long[self._c] = self.cdir * (phi - self.phase0) * self.radius
        lat[self._c] = self.cdir * (self.radius - np.hypot(dx, dy))
        head[self._c] = phi + self.cdir * (np.pi / 2)
        return long, lat, head

    def on_lanes(self, x: float, y: float, margin: float = 0.0):
        """``(on, longitudinal, lateral, heading)``: ``on`` as highway-env's ``on_lane``."""
        long, lat, head = self.query(x, y)
        on = (
            (np.abs(lat) <= self.half_width + margin)
            & (long >= -Vehicle.LENGTH)
            & (long < self.length + Vehicle.LENGTH)
        )
        return on, long, lat, head


class EgoCar(Vehicle):
    """The agent's car: speed clamped to [0, 20] m/s (a plain Vehicle reverses down to −40 m/s).
    Its lane is set by the env from the all-lane query, once per step, instead of highway-env's
    closest-lane search on every simulation frame (no other car reads it in between)."""

    MAX_SPEED = EGO_MAX_SPEED
    MIN_SPEED = 0.0

    def on_state_update(self) -> None:
        pass

    def step(self, dt: float) -> None:
        super().step(dt)
        self.speed = min(max(self.speed, 0.0), self.MAX_SPEED)


class RingCar(IDMVehicle):
    """An IDM car that keeps its lane, never reverses, and follows the nearest car ahead on its
    current lane or the next lane of its route (including the ego as it merges in front)."""

    def __init__(self, road, position, heading, speed, lane_index, destination: str):
        super().__init__(
            road, position, heading, speed, target_lane_index=lane_index, target_speed=speed, enable_lane_change=False
        )
        self.lane_index, self.lane = lane_index, road.network.get_lane(lane_index)
        self.plan_route_to(destination)
        self._next_for = self._next = None

    def on_state_update(self) -> None:
        # Lane changes are off: the lane is the target lane, which follow_road advances along the
        # route. highway-env would search all 32 lanes here, on every frame.
        if self.lane_index != self.target_lane_index:
            self.lane_index = self.target_lane_index
            self.lane = self.road.network.get_lane(self.lane_index)

    def next_lane(self):
        """The lane after the current one on the route (None at the route's end)."""
        if self._next_for != self.target_lane_index:
            self._next_for, self._next = self.target_lane_index, None
            _from, _to, _id = self.target_lane_index
            graph = self.road.network.graph
            for road in self.route or ():
                if road[0] == _to and road[1] in graph.get(_to, {}):
                    lanes = graph[_to][road[1]]
                    self._next = lanes[_id if len(lanes) == len(graph[_from][_to]) else 0]
                    break
        return self._next

    def leader(self):
        """``(car, gap)``: the nearest car ahead along the current and next lane, centre to centre."""
        lane = self.lane
        s_self = lane.local_coordinates(self.position)[0]
        searched = [(lane, 0.0)]
        nxt = self.next_lane()
        if nxt is not None:
            searched.append((nxt, lane.length))
        best, gap = None, math.inf
        for v in self.road.vehicles:
            if v is self:
                continue
            for ln, offset in searched:
                s, lat = ln.local_coordinates(v.position)
                if abs(lat) <= ln.width / 2 + 1.0 and -Vehicle.LENGTH <= s < ln.length + Vehicle.LENGTH:
                    d = s + offset - s_self
                    if 0.0 < d < gap:
                        best, gap = v, d
                    break
        return best, gap

    def act(self, action=None) -> None:
        if self.crashed:
            return
        self.follow_road()
        steering = self.steering_control(self.target_lane_index)
        steering = min(max(steering, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE)
        target = min(max(self.target_speed, 0.0), self.lane.speed_limit)
        acc = self.COMFORT_ACC_MAX * (1.0 - (max(self.speed, 0.0) / not_zero(target)) ** self.DELTA)
        front, gap = self.leader()
        if front is not None:
            acc -= self.COMFORT_ACC_MAX * (self.desired_gap(self, front) / not_zero(gap)) ** 2
        self.action = {"steering": steering, "acceleration": min(max(acc, -self.ACC_MAX), self.ACC_MAX)}

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0


class RoundaboutEnv(gym.Env):
    """See the module docstring. ``cars``: how many IDM cars circulate (1 or 2 for the registered
    ids). The simulation state is public for experts and tests: ``ego``, ``cars``, ``road``,
    ``network``, ``lanes`` (a :class:`LaneTable`)."""

    metadata = {"render_modes": []}

    def __init__(self, cars: int = 1, render_mode: str | None = None):
        if cars < 1:
            raise ValueError(f"cars must be at least 1, got {cars}")
        if render_mode is not None:
            raise ValueError("the roundabout scenarios do not render (render_mode must be None)")
        self.n_cars = cars
        self.render_mode = None
        self.network = build_network()
        self.lanes = LaneTable(self.network)
        self._goal = [self.lanes.position_of[i] for i in GOAL_LANES]
        self._other_exits = [self.lanes.position_of[i] for i in OTHER_EXIT_LANES]
        self.route_lanes = [self.network.get_lane(i) for i in EGO_ROUTE]
        self._route_polyline()
        dim = 6 * (1 + cars) + 8
        self.observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.road: Road | None = None
        self.ego: EgoCar | None = None
        self.cars: list[RingCar] = []
        self.steps = 0

    def _route_polyline(self) -> None:
        """The route's centre line as points ROUTE_STEP apart, with their heading. The entry ends
        beside the ring and the ring beside the exit (a driver changes lanes there): straight
        segments bridge those gaps, so the waypoints never jump."""
        pts, heads = [], []
        for lane in self.route_lanes:
            start = lane.position(0.0, 0.0)
            if pts:
                gap = start - pts[-1]
                steps = int(np.hypot(*gap) // ROUTE_STEP)
                heads += [math.atan2(gap[1], gap[0])] * steps
                pts += [pts[-1] + gap * (i / (steps + 1)) for i in range(1, steps + 1)]
            for s in np.arange(0.0, lane.length, ROUTE_STEP):
                pts.append(lane.position(s, 0.0))
                heads.append(lane.heading_at(s))
        self._route_xy = np.array(pts)
        self._route_heading = np.array(heads)

    # -- episode -------------------------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        self.road = road = Road(network=self.network, np_random=rng, record_history=False)
        entry = self.network.get_lane(EGO_ROUTE[0])
        s0 = rng.uniform(*EGO_START)
        v0 = rng.uniform(*EGO_SPEED)
        self.ego = EgoCar(road, entry.position(s0, 0.0), heading=entry.heading_at(s0), speed=v0)
        road.vehicles.append(self.ego)
        to_merge = entry.length - s0 + self.route_lanes[1].length
        arrival = to_merge / 8.5 + rng.uniform(*NPC_ARRIVAL_OFFSET)  # the ego would take to_merge / 8.5 s
        self.cars = []
        for upstream, speed in self._spawn_points(arrival):
            car = self._ring_car(upstream, speed, NPC_DESTINATIONS[int(rng.integers(len(NPC_DESTINATIONS)))])
            car.randomize_behavior()
            road.vehicles.append(car)
            self.cars.append(car)
        self.steps = 0
        self._update_ego_lane()
        return self._observation(), {"is_success": False, "outcome": None}

    def _spawn_points(self, arrival: float) -> list:
        """``(metres upstream of the merge, speed)`` per car. The first car reaches the merge about
        when the ego would; each other one joins the queue ahead of or behind the others, at an
        IDM-like gap, so that a second car can close the gap the ego would otherwise take. All
        start within NPC_MAX_UPSTREAM, so every car is bound through the merge."""
        rng = self.np_random
        speeds = [rng.uniform(*NPC_SPEED) for _ in range(self.n_cars)]
        lo, hi = 3.0, NPC_MAX_UPSTREAM
        first = min(max(speeds[0] * arrival, lo), hi)
        points = [first]
        for _ in range(1, self.n_cars):
            gap = rng.uniform(*NPC_GAP)
            ahead, behind = min(points) - gap, max(points) + gap
            options = [u for u in ((ahead, behind) if rng.uniform() < 0.5 else (behind, ahead)) if lo <= u <= hi]
            if not options:  # no room either side: shift the queue towards the merge
                shift = behind - hi
                points = [u - shift for u in points]
                options = [hi]
            points.append(options[0])
        return list(zip(points, speeds, strict=True))

    def _ring_car(self, upstream: float, speed: float, destination: str) -> RingCar:
        """A car on the outer ring lane ``upstream`` metres before the merge point."""
        phi = MERGE_PHASE + upstream / RING_RADIUS
        pos = np.array([RING_RADIUS * math.cos(phi), RING_RADIUS * math.sin(phi)])
        for _from, to_dict in self.network.graph.items():
            for _to, lanes in to_dict.items():
                lane = lanes[-1]
                if len(lanes) == 2 and isinstance(lane, CircularLane):
                    s, lat = lane.local_coordinates(pos)
                    if 0.0 <= s < lane.length and abs(lat) < 1e-6:
                        return RingCar(
                            self.road, lane.position(s, 0.0), lane.heading_at(s), speed, (_from, _to, 1), destination
                        )
        raise AssertionError(f"no ring lane at {upstream} m upstream of the merge")

    def step(self, action):
        a0, a1 = float(action[0]), float(action[1])
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action {action!r} is not finite")
        ego = self.ego
        ego.action = {
            "acceleration": ACC_MAX * min(max(a0, -1.0), 1.0),
            "steering": STEER_MAX * min(max(a1, -1.0), 1.0),
        }
        road = self.road
        for _ in range(FRAMES):
            for car in self.cars:
                car.act()
            road.step(DT)
        self.steps += 1
        outcome = self._outcome()
        reward = 1.0 if outcome == "success" else -1.0 if outcome in ("crash", "offroad", "wrong_way") else 0.0
        terminated = outcome is not None and outcome != "timeout"
        truncated = outcome == "timeout"
        return (
            self._observation(),
            reward,
            terminated,
            truncated,
            {"is_success": outcome == "success", "outcome": outcome},
        )

    def _update_ego_lane(self):
        """All-lane query for the ego: ``(on, aligned, longitudinal)`` per lane; sets ``ego.lane``."""
        x, y = float(self.ego.position[0]), float(self.ego.position[1])
        on, long, lat, head = self.lanes.on_lanes(x, y)
        misalign = np.abs((self.ego.heading - head + np.pi) % (2 * np.pi) - np.pi)
        aligned = on & (misalign < np.pi / 2)
        if on.any():
            k = int(np.argmin(np.where(on, np.abs(lat) + misalign, np.inf)))
            self.ego.lane_index = self.lanes.index[k]
            self.ego.lane = self.network.get_lane(self.ego.lane_index)
        return on, aligned, long

    def _outcome(self) -> str | None:
        if self.ego.crashed:
            return "crash"
        on, aligned, long = self._update_ego_lane()
        if not on.any():
            return "offroad"
        if not aligned.any():
            return "wrong_way"
        g, g2 = self._goal
        if (aligned[g] and long[g] >= SUCCESS_DISTANCE) or aligned[g2]:
            return "success"
        if any(aligned[k] and long[k] >= SUCCESS_DISTANCE for k in self._other_exits):
            return "wrong_exit"
        if self.steps >= MAX_STEPS:
            return "timeout"
        return None

    def _observation(self) -> np.ndarray:
        e = self.ego
        x, y = float(e.position[0]), float(e.position[1])
        h = e.heading
        ch, sh = math.cos(h), math.sin(h)
        vx, vy = e.speed * ch, e.speed * sh
        out = [x / POS_SCALE, y / POS_SCALE, vx / VEL_SCALE, vy / VEL_SCALE, ch, sh]
        for c in self.cars:
            hc = c.heading
            cc, sc = math.cos(hc), math.sin(hc)
            out += [
                (float(c.position[0]) - x) / POS_SCALE,
                (float(c.position[1]) - y) / POS_SCALE,
                (c.speed * cc - vx) / VEL_SCALE,
                (c.speed * sc - vy) / VEL_SCALE,
                cc * ch + sc * sh,
                sc * ch - cc * sh,
            ]
        out += self._route_features(x, y, ch, sh)
        obs = np.array(out, np.float32)
        np.clip(obs, -OBS_CLIP, OBS_CLIP, out=obs)
        return obs

    def _route_features(self, x: float, y: float, ch: float, sh: float) -> list:
        pts = self._route_xy
        k = int(np.argmin((pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2))
        hr = float(self._route_heading[k])
        cr, sr = math.cos(hr), math.sin(hr)
        dx, dy = x - float(pts[k, 0]), y - float(pts[k, 1])
        out = [(cr * dy - sr * dx) / LAT_SCALE, sr * ch - cr * sh, cr * ch + sr * sh]
        last = len(pts) - 1
        for ahead in WAYPOINTS:
            wx, wy = pts[min(last, k + int(ahead / ROUTE_STEP))]
            rx, ry = float(wx) - x, float(wy) - y
            out += [(rx * ch + ry * sh) / WAYPOINT_SCALE, (ry * ch - rx * sh) / WAYPOINT_SCALE]
        out.append(k / last)
        return out

    def render(self):
        return None
