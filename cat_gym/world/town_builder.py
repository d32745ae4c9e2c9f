"""Builds a ``TownMap`` from a small road-graph description.

A town is described by nodes (junction centres, metres) and roads between them
(lane counts per direction, straight or along a circular arc). The builder

1. trims each road back from its end nodes by the junction radius and makes its
   lanes with highway-env's lane classes (``StraightLane`` / ``CircularLane``);
2. joins incoming and outgoing lanes at each node with connector lanes
   (``PolyLaneFixedWidth`` along a cubic Bezier curve), classified LEFT / RIGHT /
   STRAIGHT by the heading change (35 degree rule), and finds which connectors of
   a junction cross each other;
3. places stop lines and light groups at signalised junctions, crosswalks,
   sidewalks and the pedestrians' path graph, buildings, poles and parked cars;
4. samples every lane once into numpy polylines (<= 0.5 m spacing).

Right-hand traffic. Everything is deterministic given the description.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cat_gym.world import geometry
from cat_gym.world.state import (
    MARK_BROKEN,
    MARK_NONE,
    MARK_SOLID,
    STATIC_BUILDING,
    STATIC_PARKED_CAR,
    STATIC_POLE,
    TownMap,
)

LANE_SAMPLE_STEP_M = 0.5
SIDEWALK_WIDTH_M = 3.0
CROSSWALK_DEPTH_M = 3.0
PARKING_STRIP_M = 2.5
PARKED_CAR_WIDTH_M = 1.9
PARKED_CAR_KERB_M = 0.1
"""Parked cars stand this far from the kerb (the outer edge of the parking strip)."""
STATIC_LANE_CLEARANCE_M = 0.3
"""Static objects keep at least this far outside the edge of every lane."""


@dataclass
class RoadSpec:
    """A road between two nodes. ``lanes_ab`` lanes run a->b, ``lanes_ba`` b->a."""

    a: int
    b: int
    lanes_ab: int = 1
    lanes_ba: int = 1
    speed_limit_mps: float = 9.0
    sidewalks: bool = True
    buildings: bool = True
    parking: bool = False
    arc_center: tuple[float, float] | None = None
    """Centre of the circle the road follows (None: straight)."""
    arc_ccw: bool | None = None
    """Whether the arc runs counter-clockwise from a to b (None: the shorter way)."""


@dataclass
class TownSpec:
    name: str
    nodes: list[tuple[float, float]]
    roads: list[RoadSpec]
    signalised: set[int] = field(default_factory=set)
    """Nodes with traffic lights (degree >= 3)."""
    lane_width_m: float = 3.5
    spawn_spacing_m: float = 30.0
    crosswalks_unsignalised: bool = False
    seed: int = 0
    """Seed of the layout decoration (building sizes, parked cars)."""


@dataclass
class _Lane:
    points: np.ndarray
    width: float
    speed: float
    marks: tuple[int, int] = (MARK_NONE, MARK_NONE)
    road: int = -1
    junction: int = -1
    turn: int = 3
    start_node: int = -1
    end_node: int = -1
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    left: int = -1
    right: int = -1
    light: int = -1
    conflicts: list[int] = field(default_factory=list)


def _sample(lane_obj, step: float) -> np.ndarray:
    length = float(lane_obj.length)
    n = max(2, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    return np.array([lane_obj.position(si, 0.0) for si in s], dtype=np.float64)


def _bezier(p0, h0, p3, h3, n: int = 24) -> np.ndarray:
    d = 0.42 * float(np.linalg.norm(np.asarray(p3) - np.asarray(p0)))
    p1 = np.asarray(p0) + d * np.array([np.cos(h0), np.sin(h0)])
    p2 = np.asarray(p3) - d * np.array([np.cos(h3), np.sin(h3)])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * np.asarray(p3)


def _arc_dphi(road: RoadSpec, nodes: np.ndarray) -> float:
    """Signed angle swept by an arc road from node a to node b."""
    c = np.asarray(road.arc_center, dtype=np.float64)
    ra, rb = nodes[road.a] - c, nodes[road.b] - c
    dphi = float(geometry.wrap_angle(np.arctan2(rb[1], rb[0]) - np.arctan2(ra[1], ra[0])))
    if road.arc_ccw is True and dphi <= 0:
        dphi += 2 * np.pi
    elif road.arc_ccw is False and dphi >= 0:
        dphi -= 2 * np.pi
    return dphi


def _pad(lists: list[list[int]], min_width: int = 1) -> np.ndarray:
    width = max([min_width] + [len(x) for x in lists])
    out = np.full((len(lists), width), -1, dtype=np.int32)
    for i, row in enumerate(lists):
        out[i, : len(row)] = row
    return out


def build_town(spec: TownSpec) -> TownMap:
    """Build the static town described by ``spec``."""
    from highway_env.road.lane import CircularLane, LineType, PolyLaneFixedWidth, StraightLane

    rng = np.random.default_rng(spec.seed)
    nodes = np.asarray(spec.nodes, dtype=np.float64)
    w = spec.lane_width_m
    num_nodes = len(nodes)

    # -- road half widths and junction radii ---------------------------------------
    def half_width(road: RoadSpec) -> float:
        return max(road.lanes_ab, road.lanes_ba) * w + (PARKING_STRIP_M if road.parking else 0.0)

    def road_dir_at(road: RoadSpec, node: int) -> np.ndarray:
        """Unit vector pointing from ``node`` along the road."""
        other = road.b if node == road.a else road.a
        if road.arc_center is None:
            d = nodes[other] - nodes[node]
        else:
            c = np.asarray(road.arc_center)
            radial = nodes[node] - c
            tangent = np.array([-radial[1], radial[0]])
            # orientation: the arc from a to b is the shorter way round
            ccw = _arc_dphi(road, nodes) > 0
            tangent = tangent if ccw else -tangent
            d = tangent if node == road.a else -tangent
        return d / np.linalg.norm(d)

    incident: list[list[int]] = [[] for _ in range(num_nodes)]
    for r_idx, road in enumerate(spec.roads):
        incident[road.a].append(r_idx)
        incident[road.b].append(r_idx)
    radius = np.zeros(num_nodes)
    for n in range(num_nodes):
        degree = len(incident[n])
        widths = [half_width(spec.roads[r]) for r in incident[n]]
        if degree >= 3:
            radius[n] = max(widths) + CROSSWALK_DEPTH_M + 2.0
        elif degree == 2:
            d0, d1 = (road_dir_at(spec.roads[r], n) for r in incident[n])
            bend = np.pi - np.arccos(np.clip(np.dot(d0, d1), -1, 1))
            radius[n] = 2.0 + max(widths) * np.tan(bend / 2) * 1.5 if bend > np.deg2rad(5) else 1.0
        else:
            radius[n] = 0.5

    lanes: list[_Lane] = []
    road_lanes: dict[tuple[int, int], list[int]] = {}  # (road, direction 0 a->b / 1 b->a) -> lanes inner..outer
    lt_map = {MARK_NONE: LineType.NONE, MARK_BROKEN: LineType.STRIPED, MARK_SOLID: LineType.CONTINUOUS}

    # -- road lanes -------------------------------------------------------------------
    for r_idx, road in enumerate(spec.roads):
        two_way = road.lanes_ab > 0 and road.lanes_ba > 0
        for direction, count in ((0, road.lanes_ab), (1, road.lanes_ba)):
            ids = []
            start_node, end_node = (road.a, road.b) if direction == 0 else (road.b, road.a)
            for i in range(count):
                offset = (i + 0.5) * w if two_way else (i - (count - 1) / 2.0) * w
                left_mark = MARK_SOLID if i == 0 else MARK_BROKEN
                right_mark = MARK_SOLID if i == count - 1 else MARK_BROKEN
                if road.arc_center is None:
                    u = nodes[end_node] - nodes[start_node]
                    u = u / np.linalg.norm(u)
                    right = np.array([u[1], -u[0]])
                    p0 = nodes[start_node] + u * radius[start_node] + right * offset
                    p1 = nodes[end_node] - u * radius[end_node] + right * offset
                    obj = StraightLane(p0, p1, width=w, line_types=(lt_map[left_mark], lt_map[right_mark]))
                else:
                    c = np.asarray(road.arc_center, dtype=np.float64)
                    ra = nodes[start_node] - c
                    big_r = float(np.linalg.norm(ra))
                    phi0 = np.arctan2(ra[1], ra[0])
                    dphi = _arc_dphi(road, nodes)
                    if direction == 1:
                        dphi = -dphi
                    ccw = dphi > 0
                    # right of travel: outwards when going counter-clockwise, inwards when clockwise
                    lane_r = big_r + offset if ccw else big_r - offset
                    trim0 = radius[start_node] / big_r
                    trim1 = radius[end_node] / big_r
                    sgn = 1.0 if ccw else -1.0
                    obj = CircularLane(c, lane_r, phi0 + sgn * trim0, phi0 + dphi - sgn * trim1, clockwise=ccw, width=w)
                pts = _sample(obj, LANE_SAMPLE_STEP_M)
                lanes.append(_Lane(pts, w, road.speed_limit_mps, (left_mark, right_mark), road=2 * r_idx + direction, start_node=start_node, end_node=end_node))
                ids.append(len(lanes) - 1)
            for k, lane_id in enumerate(ids):
                lanes[lane_id].left = ids[k - 1] if k > 0 else -1
                lanes[lane_id].right = ids[k + 1] if k + 1 < len(ids) else -1
            road_lanes[(r_idx, direction)] = ids

    def heading(pts: np.ndarray, at_end: bool) -> float:
        d = pts[-1] - pts[-2] if at_end else pts[1] - pts[0]
        return float(np.arctan2(d[1], d[0]))

    # -- junction connectors ---------------------------------------------------------------
    junction_ids = -np.ones(num_nodes, dtype=np.int64)
    junction_nodes = [n for n in range(num_nodes) if len(incident[n]) >= 3]
    for j, n in enumerate(junction_nodes):
        junction_ids[n] = j
    for n in range(num_nodes):
        incoming = []  # (road, lanes)
        outgoing = []
        for r_idx in incident[n]:
            road = spec.roads[r_idx]
            in_dir = 0 if road.b == n else 1
            out_dir = 1 - in_dir
            if road_lanes.get((r_idx, in_dir)):
                incoming.append((r_idx, road_lanes[(r_idx, in_dir)]))
            if road_lanes.get((r_idx, out_dir)):
                outgoing.append((r_idx, road_lanes[(r_idx, out_dir)]))
        is_junction = junction_ids[n] >= 0
        for in_road, in_ids in incoming:
            h_in = heading(lanes[in_ids[0]].points, True)
            options = [(o_road, o_ids) for o_road, o_ids in outgoing if o_road != in_road]
            if not options:  # dead end: allow a U-turn
                options = [(o_road, o_ids) for o_road, o_ids in outgoing]
            for out_road, out_ids in options:
                h_out = heading(lanes[out_ids[0]].points, False)
                dh = float(geometry.wrap_angle(h_out - h_in))
                if not is_junction or abs(dh) < np.deg2rad(35.0):
                    turn = 2 if is_junction else 3
                    pairs = [(in_ids[i], out_ids[min(i, len(out_ids) - 1)]) for i in range(len(in_ids))]
                elif dh > 0:
                    turn = 0
                    pairs = [(in_ids[0], out_ids[0])]
                else:
                    turn = 1
                    pairs = [(in_ids[-1], out_ids[-1])]
                for src, dst in pairs:
                    p0 = lanes[src].points[-1]
                    p3 = lanes[dst].points[0]
                    curve = _bezier(p0, heading(lanes[src].points, True), p3, heading(lanes[dst].points, False))
                    obj = PolyLaneFixedWidth([tuple(p) for p in curve], width=w)
                    pts = _sample(obj, LANE_SAMPLE_STEP_M)
                    speed = min(lanes[src].speed, lanes[dst].speed)
                    # a bend (no junction) keeps the markings of the road it continues
                    marks = (MARK_NONE, MARK_NONE) if is_junction else lanes[src].marks
                    lanes.append(_Lane(pts, w, speed, marks, road=-1, junction=int(junction_ids[n]), turn=turn, start_node=n, end_node=n))
                    cid = len(lanes) - 1
                    lanes[src].successors.append(cid)
                    lanes[cid].predecessors.append(src)
                    lanes[cid].successors.append(dst)
                    lanes[dst].predecessors.append(cid)

    # conflicts between connectors of one junction
    for j, n in enumerate(junction_nodes):
        conns = [i for i, ln in enumerate(lanes) if ln.junction == j]
        coarse = {i: lanes[i].points[::4] if len(lanes[i].points) > 8 else lanes[i].points for i in conns}
        for ia in range(len(conns)):
            for ib in range(ia + 1, len(conns)):
                a, b = conns[ia], conns[ib]
                la, lb = lanes[a], lanes[b]
                if la.predecessors == lb.predecessors:
                    continue  # diverging from the same lane
                if la.successors == lb.successors:
                    hit = True  # merging into the same lane
                else:
                    pa, pb = coarse[a], coarse[b]
                    hit = bool(
                        geometry.segments_intersect(pa[:-1, None], pa[1:, None], pb[None, :-1], pb[None, 1:]).any()
                    )
                if hit:
                    la.conflicts.append(b)
                    lb.conflicts.append(a)

    # -- traffic lights ------------------------------------------------------------------------
    light_p0, light_p1, light_lane, light_junction, light_group = [], [], [], [], []
    for n in junction_nodes:
        if n not in spec.signalised:
            continue
        # group incoming roads by axis
        axes: list[float] = []
        road_group: dict[int, int] = {}
        for r_idx in incident[n]:
            ang = float(np.arctan2(*road_dir_at(spec.roads[r_idx], n)[::-1])) % np.pi
            for g, ax in enumerate(axes):
                diff = abs(ang - ax) % np.pi
                if min(diff, np.pi - diff) < np.deg2rad(30.0):
                    road_group[r_idx] = g
                    break
            else:
                axes.append(ang)
                road_group[r_idx] = len(axes) - 1
        for r_idx in incident[n]:
            road = spec.roads[r_idx]
            in_dir = 0 if road.b == n else 1
            for lane_id in road_lanes.get((r_idx, in_dir), []):
                ln = lanes[lane_id]
                end = ln.points[-1]
                h = heading(ln.points, True)
                left = np.array([-np.sin(h), np.cos(h)]) * (ln.width / 2)
                light_p0.append(end + left)
                light_p1.append(end - left)
                light_lane.append(lane_id)
                light_junction.append(int(junction_ids[n]))
                light_group.append(road_group[r_idx])
                ln.light = len(light_lane) - 1

    # -- sidewalks, crosswalks, pedestrian graph ----------------------------------------------------
    walk_points: list[np.ndarray] = []
    walk_edges: list[tuple[int, int, int]] = []  # (p, q, light or -1 / -2)
    edge_cross: list[np.ndarray] = []  # vector across the road, for sidewalk edges
    sidewalk_quads, crosswalk_quads = [], []
    corner_point: dict[tuple[int, int, int], int] = {}  # (node, road, side) -> walk point

    def add_point(p: np.ndarray) -> int:
        walk_points.append(np.asarray(p, dtype=np.float64))
        return len(walk_points) - 1

    for r_idx, road in enumerate(spec.roads):
        if not road.sidewalks or road.arc_center is not None:
            continue
        u = nodes[road.b] - nodes[road.a]
        length = np.linalg.norm(u)
        u = u / length
        left = np.array([-u[1], u[0]])
        off = half_width(road) + SIDEWALK_WIDTH_M / 2
        for side in (+1, -1):
            ends = []
            for node, sgn, dist in ((road.a, 1.0, radius[road.a]), (road.b, -1.0, radius[road.b])):
                inset = dist - CROSSWALK_DEPTH_M / 2 - 1.0 if len(incident[node]) >= 3 else dist
                p = nodes[node] + sgn * u * inset + side * left * off
                pid = add_point(p)
                corner_point[(node, r_idx, side if node == road.a else -side)] = pid
                ends.append(pid)
            walk_edges.append((ends[0], ends[1], -1))
            edge_cross.append(-side * left * 2 * off)
            pa, pb = walk_points[ends[0]], walk_points[ends[1]]
            hw = side * left * SIDEWALK_WIDTH_M / 2
            sidewalk_quads.append([pa + hw, pb + hw, pb - hw, pa - hw])
    for n in range(num_nodes):
        roads_here = [r for r in incident[n] if (n, r, 1) in corner_point]
        if not roads_here:
            continue
        angles = [float(np.arctan2(*road_dir_at(spec.roads[r], n)[::-1])) for r in roads_here]
        order = [roads_here[i] for i in np.argsort(angles)]
        signalised = n in spec.signalised
        for k, r_idx in enumerate(order):
            # side +1 is the left of the direction pointing away from the node
            if len(order) > 1:
                nxt = order[(k + 1) % len(order)]
                walk_edges.append((corner_point[(n, r_idx, 1)], corner_point[(n, nxt, -1)], -1))
                edge_cross.append(np.zeros(2))
            if len(incident[n]) >= 3 and (signalised or spec.crosswalks_unsignalised):
                road = spec.roads[r_idx]
                in_dir = 0 if road.b == n else 1
                in_lanes = road_lanes.get((r_idx, in_dir), [])
                light = lanes[in_lanes[0]].light if (in_lanes and signalised) else -2
                p, q = corner_point[(n, r_idx, 1)], corner_point[(n, r_idx, -1)]
                walk_edges.append((p, q, light))
                edge_cross.append(np.zeros(2))
                a_pt, b_pt = walk_points[p], walk_points[q]
                u = road_dir_at(road, n) * CROSSWALK_DEPTH_M / 2
                crosswalk_quads.append([a_pt + u, b_pt + u, b_pt - u, a_pt - u])
    # directed walk segments
    walk_p0, walk_p1, walk_light, seg_from, walk_cross = [], [], [], [], []
    for (p, q, light), cross in zip(walk_edges, edge_cross):
        for s, e in ((p, q), (q, p)):
            walk_cross.append(cross)
            walk_p0.append(walk_points[s])
            walk_p1.append(walk_points[e])
            walk_light.append(light)
            seg_from.append((s, e))
    starts: dict[int, list[int]] = {}
    for g, (s, _) in enumerate(seg_from):
        starts.setdefault(s, []).append(g)
    walk_next = []
    for g, (s, e) in enumerate(seg_from):
        nxt = [h for h in starts.get(e, []) if seg_from[h][1] != s] or starts.get(e, [])
        walk_next.append(nxt)

    # -- static layout: buildings, poles, parked cars ---------------------------------------------------
    statics: list[tuple[float, float, float, float, float, int]] = []
    for r_idx, road in enumerate(spec.roads):
        if road.arc_center is not None:
            continue
        u = nodes[road.b] - nodes[road.a]
        length = float(np.linalg.norm(u))
        u = u / length
        left = np.array([-u[1], u[0]])
        yaw = float(np.arctan2(u[1], u[0]))
        hw = half_width(road)
        s0, s1 = radius[road.a] + 6.0, length - radius[road.b] - 6.0
        for side in (+1, -1):
            if road.buildings and s1 - s0 > 8.0:
                s = s0
                while s < s1 - 6.0:
                    blen = float(min(rng.uniform(10.0, 22.0), s1 - s))
                    depth = float(rng.uniform(8.0, 14.0))
                    setback = hw + SIDEWALK_WIDTH_M + 1.0 + depth / 2
                    c = nodes[road.a] + u * (s + blen / 2) + side * left * setback
                    statics.append((c[0], c[1], yaw, blen, depth, STATIC_BUILDING))
                    s += blen + float(rng.uniform(2.0, 6.0))
            if road.sidewalks:
                s = s0
                while s < s1:
                    c = nodes[road.a] + u * s + side * left * (hw + SIDEWALK_WIDTH_M - 0.4)
                    statics.append((c[0], c[1], yaw, 0.3, 0.3, STATIC_POLE))
                    s += 25.0
            if road.parking:
                s = s0
                while s < s1 - 5.0:
                    if rng.random() < 0.45:
                        # against the kerb: 0.5 m clear of the lane's edge (centred in the
                        # strip it stood 0.15 m off it, and a car drifting 0.7 m in its lane hit it)
                        c = nodes[road.a] + u * (s + 2.3) + side * left * (hw - PARKED_CAR_KERB_M - 0.5 * PARKED_CAR_WIDTH_M)
                        statics.append((c[0], c[1], yaw, 4.5, PARKED_CAR_WIDTH_M, STATIC_PARKED_CAR))
                    s += 7.0

    # -- spawn points on road lanes -------------------------------------------------------------------------
    spawn_lane, spawn_s = [], []
    for lane_id, ln in enumerate(lanes):
        if ln.road < 0:
            continue
        length = float(np.sum(np.linalg.norm(np.diff(ln.points, axis=0), axis=1)))
        s = 6.0
        while s < length - 6.0:
            spawn_lane.append(lane_id)
            spawn_s.append(s)
            s += spec.spawn_spacing_m

    return _assemble(spec, lanes, light_p0, light_p1, light_lane, light_junction, light_group, nodes, junction_nodes, radius,
                     crosswalk_quads, sidewalk_quads, walk_p0, walk_p1, walk_next, walk_light, walk_cross, statics, spawn_lane, spawn_s)


def _clear_of_lanes(boxes: np.ndarray, points: np.ndarray, clearance: np.ndarray) -> np.ndarray:
    """(N,) bool: which boxes ``[x, y, yaw, length, width]`` stay farther than
    ``clearance[j]`` from every lane point ``points[j]``."""
    keep = np.ones(len(boxes), dtype=bool)
    if len(boxes) == 0:
        return keep
    cell = 8.0
    keys = np.floor(points / cell).astype(np.int64)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    sorted_keys = keys[order]
    uniq, first, counts = np.unique(sorted_keys, axis=0, return_index=True, return_counts=True)
    where = {(int(a), int(b)): (int(f), int(c)) for (a, b), f, c in zip(uniq, first, counts)}
    reach = float(clearance.max())
    for k, (x, y, yaw, length, width) in enumerate(boxes):
        r = 0.5 * float(np.hypot(length, width)) + reach
        cx0, cx1 = int(np.floor((x - r) / cell)), int(np.floor((x + r) / cell))
        cy0, cy1 = int(np.floor((y - r) / cell)), int(np.floor((y + r) / cell))
        idx = [order[f:f + c] for gx in range(cx0, cx1 + 1) for gy in range(cy0, cy1 + 1)
               if (f_c := where.get((gx, gy))) is not None for f, c in [f_c]]
        if not idx:
            continue
        idx = np.concatenate(idx)
        d = points[idx] - (x, y)
        c, s = np.cos(yaw), np.sin(yaw)
        lx = np.maximum(np.abs(c * d[:, 0] + s * d[:, 1]) - 0.5 * length, 0.0)
        ly = np.maximum(np.abs(-s * d[:, 0] + c * d[:, 1]) - 0.5 * width, 0.0)
        if np.any(lx * lx + ly * ly < clearance[idx] ** 2):
            keep[k] = False
    return keep


def _assemble(spec, lanes, light_p0, light_p1, light_lane, light_junction, light_group, nodes, junction_nodes, radius,
              crosswalk_quads, sidewalk_quads, walk_p0, walk_p1, walk_next, walk_light, walk_cross, statics, spawn_lane, spawn_s) -> TownMap:
    points, yaws, s_all, lane_of, starts, counts, steps, lengths = [], [], [], [], [], [], [], []
    offset = 0
    for lane_id, ln in enumerate(lanes):
        pts, step = geometry.resample_polyline(ln.points, LANE_SAMPLE_STEP_M)
        d = np.gradient(pts, axis=0)
        yaw = np.arctan2(d[:, 1], d[:, 0])
        points.append(pts)
        yaws.append(yaw)
        s_all.append(np.arange(len(pts)) * step)
        lane_of.append(np.full(len(pts), lane_id, dtype=np.int32))
        starts.append(offset)
        counts.append(len(pts))
        steps.append(step)
        lengths.append(step * (len(pts) - 1))
        offset += len(pts)
    lane_points = np.concatenate(points)
    statics_arr = np.array([s[:5] for s in statics], dtype=np.float64).reshape(-1, 5)
    # a road that crosses a block of another (a diagonal one) must not run through its
    # buildings, poles or parked cars: drop those that reach into any lane
    lane_widths = np.concatenate([np.full(len(p), ln.width) for p, ln in zip(points, lanes)])
    keep = _clear_of_lanes(statics_arr, lane_points, 0.5 * lane_widths + STATIC_LANE_CLEARANCE_M)
    statics = [st for st, k in zip(statics, keep) if k]
    statics_arr = statics_arr[keep]
    all_xy = [lane_points]
    if len(statics_arr):
        all_xy.append(statics_arr[:, :2])
    all_xy = np.concatenate(all_xy)
    margin = 30.0
    bounds = np.array([all_xy[:, 0].min() - margin, all_xy[:, 1].min() - margin, all_xy[:, 0].max() + margin, all_xy[:, 1].max() + margin])
    as_f = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, 2)  # noqa: E731
    return TownMap(
        name=spec.name,
        bounds=bounds,
        lane_points=lane_points,
        lane_point_yaw=np.concatenate(yaws),
        lane_point_s=np.concatenate(s_all),
        lane_point_lane=np.concatenate(lane_of),
        lane_start=np.asarray(starts, dtype=np.int64),
        lane_num_points=np.asarray(counts, dtype=np.int64),
        lane_step_m=np.asarray(steps),
        lane_length_m=np.asarray(lengths),
        lane_width_m=np.array([ln.width for ln in lanes]),
        lane_speed_limit_mps=np.array([ln.speed for ln in lanes]),
        lane_marks=np.array([ln.marks for ln in lanes], dtype=np.uint8),
        lane_successors=_pad([ln.successors for ln in lanes]),
        lane_predecessors=_pad([ln.predecessors for ln in lanes]),
        lane_left=np.array([ln.left for ln in lanes], dtype=np.int32),
        lane_right=np.array([ln.right for ln in lanes], dtype=np.int32),
        lane_junction=np.array([ln.junction for ln in lanes], dtype=np.int32),
        lane_road=np.array([ln.road for ln in lanes], dtype=np.int32),
        lane_conflicts=_pad([ln.conflicts for ln in lanes]),
        lane_light=np.array([ln.light for ln in lanes], dtype=np.int32),
        lane_turn=np.array([ln.turn for ln in lanes], dtype=np.int8),
        junction_center=nodes[junction_nodes].reshape(-1, 2),
        junction_radius_m=radius[junction_nodes],
        junction_signalised=np.array([n in spec.signalised for n in junction_nodes], dtype=bool),
        light_p0=as_f(light_p0),
        light_p1=as_f(light_p1),
        light_lane=np.asarray(light_lane, dtype=np.int32),
        light_junction=np.asarray(light_junction, dtype=np.int32),
        light_group=np.asarray(light_group, dtype=np.int32),
        crosswalks=np.asarray(crosswalk_quads, dtype=np.float64).reshape(-1, 4, 2),
        sidewalks=np.asarray(sidewalk_quads, dtype=np.float64).reshape(-1, 4, 2),
        walk_p0=as_f(walk_p0),
        walk_p1=as_f(walk_p1),
        walk_next=_pad(walk_next),
        walk_crossing_light=np.asarray(walk_light, dtype=np.int32),
        static_boxes=statics_arr,
        static_kind=np.array([s[5] for s in statics], dtype=np.int8),
        spawn_lane=np.asarray(spawn_lane, dtype=np.int32),
        spawn_s=np.asarray(spawn_s, dtype=np.float64),
        walk_cross=as_f(walk_cross),
    )
