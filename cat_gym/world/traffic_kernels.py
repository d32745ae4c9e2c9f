"""The compiled kernels of a tick of background traffic (``vehicles.BackgroundTraffic``'s) and the
rules' constants they read.

``_traffic_step`` is one tick for every vehicle: leaders from the ``(lane, s)`` sort
(``_lane_order``), the stop points of each lane's head (``_stop_points``: lights, room on
the exit lane, taking turns before conflicting connectors), the egos and pedestrians on the
way ahead (``_path_points``, ``_path_box_hit``, ``_along_path``), IDM and motion along the
lanes; ``_lane_change_kernel`` the lane changes; ``_lane_poses`` the poses on the lane
polylines. The constants are read when a kernel compiles.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cat_gym.world.queries import rects_overlap
from cat_gym.world.state import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW
from cat_gym.world.traffic_lights import GREEN_S, YELLOW_S

_KEY = 1.0e5  # lane stride of the (lane, s) sort key; lanes are far shorter
YIELD_ZONE_M = 10.0
"""The head of a lane competes for the junction connector it takes next this far (or its
comfortable braking distance plus 2 m, if longer) before the stop line."""
GAP_MARGIN_S = 1.0
"""A vehicle enters a junction connector only if it would have left each conflict zone
this long before the first conflicting vehicle that can no longer stop could be there
(both estimated at full acceleration)."""
SNEAK_M = 3.0
SNEAK_AFTER_S = 1.0
"""A head that has waited for its turn this long, within this distance of the stop line,
may still go on yellow (as if it had waited inside the junction)."""
LINE_MARGIN_S = 1.0
"""A head waiting for its turn crosses the stop line on green or yellow (pulling forward,
or going on yellow) only if, accelerating at half the comfortable rate, it would pass it
this long before red."""
LOOKAHEAD_M = 100.0
"""A vehicle looks for its leader on the lanes ahead up to about this far."""
EXIT_CHECK_M = 30.0
"""The head of a lane checks for room on its exit lane from this far before the stop line."""
PULL_IN_M = 1.0
"""How far past the stop line a head waiting for its turn at a light pulls forward."""
CLEAR_JUNCTION_MPS = 0.5
"""An ego slower than this (standing) that the box of a lane's head would meet on its way
through the junction ahead (the connector and its own length beyond it) keeps that head
at its stop line: it does not drive in and stop in the junction, where it would stand in
the ego's way for as long as the ego stood in its own (a long vehicle turning past an ego
that waits at the next stop line)."""
STANDING_EGO_MARGIN_M = 0.02
"""A vehicle keeps its box this much larger (not the 0.3 m it keeps from a moving ego) when
it slides it along its way towards an ego standing still (slower than ``CLEAR_JUNCTION_MPS``):
a truck on a bend passes an ego that waits in the other lane wherever their boxes clear,
instead of standing, its corner 0.1-0.3 m from the ego, as long as the ego stands for it."""
YIELD_GIVE_UP_S = 20.0
"""After competing this long for its connector, a head no longer waits for an ego in a
conflicting connector (one parked in the junction; its forward box still stops it
short of the ego). It always waits for background vehicles: they clear."""

# why a vehicle braked, per vehicle and tick (``BackgroundTraffic.why``)
WHY_FREE, WHY_LEADER, WHY_LEADER_AHEAD, WHY_LIGHT, WHY_YIELD, WHY_EXIT_FULL, WHY_OBSTACLE = 0, 1, 2, 3, 4, 5, 6
WHY_NAMES = ("free", "leader", "leader ahead", "light", "yield", "exit full", "obstacle")


@numba.njit(cache=True)
def _pick_successor(successors, num_succ, lane, u):
    """The successor of ``lane`` picked by a uniform draw ``u`` in [0, 1); -1 at a dead end."""
    k = num_succ[lane]
    if k == 0:
        return -1
    return successors[lane, min(int(u * k), k - 1)]


@numba.njit(cache=True)
def _lane_order(lane, s, ego_lane, ego_s, perm):
    """All vehicles, then the egos that are on a lane, sorted by (lane, s): the order,
    the sorted keys ``lane * 1e5 + s`` and ``ego_of``, the ego behind each entry
    ``n + m`` of the order (``n`` vehicles). ``perm`` (n,): the vehicles in the order of
    the last call, sorted again in place (by insertion: from one tick to the next only
    the few vehicles that changed lanes move far in it)."""
    n = lane.shape[0]
    key = np.empty(n)
    for i in range(n):
        key[i] = lane[i] * _KEY + s[i]
    for r in range(1, n):
        p = perm[r]
        kp = key[p]
        q = r - 1
        while q >= 0 and key[perm[q]] > kp:
            perm[q + 1] = perm[q]
            q -= 1
        perm[q + 1] = p
    m = 0
    for k in range(ego_lane.shape[0]):
        if ego_lane[k] >= 0:
            m += 1
    ego_of = np.empty(m, dtype=np.int64)
    ego_key = np.empty(m)
    ego_rank = np.empty(m, dtype=np.int64)  # the egos' entries n + e, sorted by key
    m = 0
    for k in range(ego_lane.shape[0]):
        if ego_lane[k] >= 0:
            ego_of[m] = k
            ego_key[m] = ego_lane[k] * _KEY + ego_s[k]
            q = m
            while q > 0 and ego_key[ego_rank[q - 1]] > ego_key[m]:
                ego_rank[q] = ego_rank[q - 1]
                q -= 1
            ego_rank[q] = m
            m += 1
    order = np.empty(n + m, dtype=np.int64)
    sorted_key = np.empty(n + m)
    iv, ie = 0, 0
    for r in range(n + m):
        if ie < m and (iv >= n or ego_key[ego_rank[ie]] < key[perm[iv]]):
            order[r] = n + ego_rank[ie]
            sorted_key[r] = ego_key[ego_rank[ie]]
            ie += 1
        else:
            order[r] = perm[iv]
            sorted_key[r] = key[perm[iv]]
            iv += 1
    return order, sorted_key, ego_of


@numba.njit(cache=True)
def _lane_change_kernel(lane, s, speed, length, lateral, kind, next_lane, wait_s, gap, rnd, perm, is_conn, lane_len, lane_left, lane_right,
                        lane_width, successors, num_succ, ego_lane, ego_s, probability, bicycle):
    """Lane changes on multi-lane roads (in place): a vehicle held up (gap < 25 m) moves to a
    neighbour lane with at least 8 m more room ahead and a safe gap behind."""
    n = lane.shape[0]
    order, sorted_key, ego_of = _lane_order(lane, s, ego_lane, ego_s, perm)
    total = order.shape[0]
    for i in range(n):
        if rnd[i, 0] >= probability or is_conn[lane[i]] or lateral[i] != 0.0 or kind[i] == bicycle:
            continue
        li = lane[i]
        if s[i] <= 5.0 or lane_len[li] - s[i] <= 30.0 or gap[i] >= 25.0:
            continue
        go_left = rnd[i, 1] < 0.5
        target = lane_left[li] if go_left else lane_right[li]
        if target < 0:
            continue
        s_t = s[i] * lane_len[target] / lane_len[li]
        pos = np.searchsorted(sorted_key, target * _KEY + s_t)
        ahead, behind, back_v = np.inf, np.inf, 0.0
        if pos < total:
            j = order[pos]
            lj = lane[j] if j < n else ego_lane[ego_of[j - n]]
            if lj == target:
                ahead = (s[j] if j < n else ego_s[ego_of[j - n]]) - s_t - length[i]
        if pos > 0:
            j = order[pos - 1]
            lj = lane[j] if j < n else ego_lane[ego_of[j - n]]
            if lj == target:
                behind = s_t - (s[j] if j < n else ego_s[ego_of[j - n]]) - length[i]
                back_v = speed[j] if j < n else 0.0
        if ahead > min(gap[i], 1e6) + 8.0 and ahead > 8.0 and behind > 6.0 + 1.2 * back_v:
            lane[i] = target
            s[i] = s_t
            lateral[i] = -lane_width[target] if go_left else lane_width[target]
            next_lane[i] = _pick_successor(successors, num_succ, target, rnd[i, 2])
            wait_s[i] = 0.0


@numba.njit(cache=True)
def travel_time(d, v, a, vmax):
    """Time (s) to cover ``d`` m from speed ``v`` accelerating at ``a`` up to ``vmax`` (0 if d <= 0)."""
    if d <= 0.0:
        return 0.0
    if v >= vmax:
        return d / vmax
    t_acc = (vmax - v) / a
    d_acc = v * t_acc + 0.5 * a * t_acc * t_acc
    if d <= d_acc:
        return (math.sqrt(v * v + 2.0 * a * d) - v) / a
    return t_acc + (d - d_acc) / vmax


PATH_BUFFER = 1024
"""Room for the centre-line points of the way ahead that ``_path_points`` lists."""


@numba.njit(cache=True)
def _path_points(lane, s, next_lane, reach, lane_len, lane_start, lane_num_points, lane_step, successors, num_succ, out_idx, out_d):
    """The centre-line points of the lanes a vehicle at ``s`` on ``lane`` will follow
    (``lane``, ``next_lane``, and on through lanes with one successor) in the next
    ``reach`` m, in order: their indices into the town's lane points in ``out_idx`` and
    their distances ahead along the lanes in ``out_d``; returns how many."""
    n = 0
    ahead = 0.0  # distance from the vehicle to the start of the lane being scanned
    for depth in range(3):
        step = lane_step[lane]
        first = int(s / step) + 1 if depth == 0 else 0
        p0 = lane_start[lane]
        for q in range(first, lane_num_points[lane]):
            d = ahead + q * step - (s if depth == 0 else 0.0)
            if d > reach or n == out_idx.shape[0]:
                return n
            out_idx[n] = p0 + q
            out_d[n] = d
            n += 1
        ahead += lane_len[lane] - (s if depth == 0 else 0.0)
        if depth == 0:
            lane = next_lane
        elif num_succ[lane] == 1:
            lane = successors[lane, 0]
        else:
            break
        if lane < 0:
            break
    return n


@numba.njit(cache=True)
def _along_path(path_idx, path_d, n, ox, oy, half_band, points):
    """How far ahead (m, along the lanes) a vehicle reaches the point ``(ox, oy)``, if
    that lies within ``half_band`` of the centre line of its way ahead (the ``n`` points
    of ``_path_points``); inf if not."""
    best, best_d = np.inf, np.inf
    r2 = half_band * half_band
    for j in range(n):
        dx = points[path_idx[j], 0] - ox
        dy = points[path_idx[j], 1] - oy
        e2 = dx * dx + dy * dy
        if e2 < r2 and e2 < best:
            best, best_d = e2, path_d[j]
        elif best_d < np.inf:
            return best_d  # past the point of the path nearest to it
    return best_d


@numba.njit(cache=True)
def _path_box_hit(path_idx, path_d, n, half_len, half_wid, bx, by, byaw, bhl, bhw, points, point_yaw):
    """How far (m, along the lanes) a vehicle can move its centre along its way ahead
    (the ``n`` points of ``_path_points``) before its box (half extents ``half_len,
    half_wid``) touches the box ``(bx, by, byaw, bhl, bhw)``; 0 if they touch already,
    inf if not on that way. Exact boxes, so that a vehicle does not stop for an ego
    beside its path (an ego waiting for it would wait for ever)."""
    bc, bs = math.cos(byaw), math.sin(byaw)
    prev = 0.0
    for j in range(n):
        k = path_idx[j]
        h = point_yaw[k]
        if rects_overlap(points[k, 0], points[k, 1], math.cos(h), math.sin(h), half_len, half_wid, bx, by, bc, bs, bhl, bhw):
            return prev
        prev = path_d[j]
    return np.inf


@numba.njit(cache=True)
def _passes_before_red(to_line, v, a, vmax, state, in_state_s):
    """Whether a vehicle ``to_line`` m before the stop line of a light that has been in
    ``state`` for ``in_state_s`` would pass the line (at half the acceleration ``a``)
    ``LINE_MARGIN_S`` before the light turns red."""
    if state == LIGHT_GREEN:
        left = GREEN_S + YELLOW_S - in_state_s
    elif state == LIGHT_YELLOW:
        left = YELLOW_S - in_state_s
    else:
        return False
    return travel_time(to_line + 0.5, v, 0.5 * a, vmax) + LINE_MARGIN_S <= left


@numba.njit(cache=True)
def _conflict_zones(lane_start, lane_num_points, lane_step, points, conflicts, reach):
    """(L, M, 4) for the ``k``-th conflict ``c`` of connector ``a``: the conflict zone, where
    their centre lines are closer than ``reach``, as arc lengths ``[from, to]`` on ``a``,
    then on ``c`` (a vehicle on ``c`` is in the way of one entering ``a`` until its rear
    has passed ``to`` on ``c``)."""
    num_lanes, m = conflicts.shape
    out = np.zeros((num_lanes, m, 4))
    for a in range(num_lanes):
        for k in range(m):
            c = conflicts[a, k]
            if c < 0:
                break
            out[a, k, 0], out[a, k, 1] = _near_span(a, c, lane_start, lane_num_points, lane_step, points, reach)
            out[a, k, 2], out[a, k, 3] = _near_span(c, a, lane_start, lane_num_points, lane_step, points, reach)
    return out


@numba.njit(cache=True)
def _near_span(a, c, lane_start, lane_num_points, lane_step, points, reach):
    """The first and last arc length on lane ``a`` closer than ``reach`` to a point of lane
    ``c`` (the whole lane if none is)."""
    pa, na = lane_start[a], lane_num_points[a]
    pc, nc = lane_start[c], lane_num_points[c]
    r2 = reach * reach
    lo, hi = -1, -1
    for p in range(na):
        for q in range(nc):
            dx = points[pc + q, 0] - points[pa + p, 0]
            dy = points[pc + q, 1] - points[pa + p, 1]
            if dx * dx + dy * dy < r2:
                if lo < 0:
                    lo = p
                hi = p
                break
    if lo < 0:
        lo, hi = 0, na - 1
    return lo * lane_step[a], hi * lane_step[a]


@numba.njit(cache=True)
def _stop_points(lane, s, speed, cruise, length, next_lane, wait_s, rnd, light_clock, first_on, nxt_same, room, ego_of,
                 lane_len, lane_light, is_conn, conflicts, zones, turn_delay, lane_vmax, successors, num_succ, light_state,
                 ego, ego_s, idm, dt):
    """Why the head of each lane stops before the lane's end this tick (``WHY_FREE``: it
    does not; nor do the vehicles behind a head, whose leader is nearer than the end).

    A red light, or a yellow one that it can still stop for, stops it at the stop line. The
    head of a lane before a junction connector waits while the exit lane has no room for it
    (it must not block the junction: it takes another way out if one has room). Within
    ``YIELD_ZONE_M`` of the line the heads before conflicting connectors take turns, in
    the order of ``eta - wait + turn delay`` (time to the stop line less the time spent
    there; heads that can no longer stop comfortably first, by arrival): a head yields to
    one before it that goes or waits only for its conflict zones to clear. Whoever has its
    turn still waits until it would have left each conflict zone ``GAP_MARGIN_S`` before a
    vehicle that cannot stop anymore (in the conflicting connector, or committed to it)
    can be there. ``first_on``, ``nxt_same``, ``ego_of``: the lane order (see
    ``_traffic_step``); ``room`` (L,): the room left on each lane for one more vehicle from
    the junction before it. Adds ``dt`` to ``wait_s`` of the heads competing for a connector."""
    a_max, b_comf, s0 = idm[0], idm[1], idm[3]
    n = lane.shape[0]
    num_lanes = lane_len.shape[0]
    stop_of = np.zeros(n, dtype=np.int8)
    comp = np.empty(n, dtype=np.int64)
    keys = np.empty(n)
    etas = np.empty(n)
    m = 0
    for i in range(n):
        if nxt_same[i] >= 0:
            continue
        li = lane[i]
        v = speed[i]
        to_line = lane_len[li] - s[i] - 0.5 * length[i] - 0.5
        stop = WHY_FREE
        lt = lane_light[li]
        if lt >= 0 and to_line > -0.5:
            st = light_state[lt]
            if st == LIGHT_RED:
                stop = WHY_LIGHT
            elif st == LIGHT_YELLOW and to_line > v * v / (2.0 * b_comf):
                # a head that has waited for its turn at the line may still go if it passes
                # the line before red (as if it had waited inside the junction)
                if not (to_line < SNEAK_M and wait_s[i] >= SNEAK_AFTER_S
                        and _passes_before_red(to_line, v, a_max, lane_vmax[li], st, light_clock[lt, 1])):
                    stop = WHY_LIGHT
        nl = next_lane[i]
        if nl >= 0 and is_conn[nl] and not is_conn[li] and stop == WHY_FREE:
            if -0.5 < to_line < EXIT_CHECK_M:
                need = length[i] + s0
                if room[successors[nl, 0]] < need:
                    stop = WHY_EXIT_FULL
                    if to_line < YIELD_ZONE_M:
                        k = num_succ[li]
                        for q in range(k):
                            alt = successors[li, (int(rnd[i] * k) + q) % k]
                            if alt != nl and room[successors[alt, 0]] >= need:
                                nl = alt
                                next_lane[i] = alt
                                stop = WHY_FREE
                                break
            if stop == WHY_FREE and to_line < max(YIELD_ZONE_M, 2.0 + v * v / (2.0 * b_comf)):
                eta = travel_time(max(to_line, 0.0), v, a_max, max(cruise[i] * lane_vmax[li], 0.5))
                wait_s[i] += dt
                comp[m] = i
                etas[m] = eta
                if v > 1.0 and to_line < v * v / (2.0 * b_comf):  # can no longer stop comfortably
                    keys[m] = eta - 1.0e6
                else:
                    keys[m] = eta - wait_s[i] + turn_delay[nl]
                m += 1
        stop_of[i] = stop
    # the turns, in order; per connector: 1 its head goes, 2 waits for its zones to clear,
    # 3 goes and cannot stop (arriving at the stop line in ``arrive`` s)
    state = np.zeros(num_lanes, dtype=np.int8)
    arrive = np.empty(num_lanes)
    for r in np.argsort(keys[:m]):
        i = comp[r]
        a = next_lane[i]
        committed = keys[r] < -1.0e5
        to_line = lane_len[lane[i]] - s[i] - 0.5 * length[i] - 0.5
        v = speed[i]
        vmax_i = max(cruise[i] * lane_vmax[a], 0.5)
        go = 1
        for k in range(conflicts.shape[1]):
            c = conflicts[a, k]
            if c < 0:
                break
            if state[c] == 1 or state[c] == 2:
                go = -1  # not its turn
                break
            f = first_on[c]
            if f < 0 and state[c] != 3:
                continue
            t_clear = travel_time(to_line + 0.5 + zones[a, k, 1] + length[i], v, a_max, vmax_i) + GAP_MARGIN_S
            t_foe = arrive[c] + zones[a, k, 2] / lane_vmax[c] if state[c] == 3 else np.inf
            while f >= 0 and t_foe > t_clear:
                if f < n:
                    fs, fl, fv = s[f], length[f], speed[f]
                else:
                    e = ego_of[f - n]
                    fs, fl, fv = ego_s[e], ego[e, 4], ego[e, 3]
                if fs - 0.5 * fl >= zones[a, k, 3]:
                    break  # past the zone, and so are the ones ahead of it
                if f < n or wait_s[i] < YIELD_GIVE_UP_S:
                    t_foe = min(t_foe, travel_time(zones[a, k, 2] - fs - 0.5 * fl, fv, a_max, lane_vmax[c]))
                f = nxt_same[f]
            if t_foe <= t_clear:
                go = 0  # its zone is not clear in time
                break
        if go == 1:
            state[a] = 3 if committed else 1
            arrive[a] = etas[r]
        else:
            stop_of[i] = WHY_YIELD
            state[a] = 2 if go == 0 else 0
    return stop_of


@numba.njit(cache=True)
def _traffic_step(lane, s, speed, cruise, length, width, next_lane, wait_s, xy, yaw, rnd, lateral, why, light_clock, perm,
                  lane_len, lane_light, is_conn, conflicts, zones, turn_delay, lane_vmax, successors, num_succ,
                  lane_start, lane_num_points, lane_step, points, point_yaw, light_state,
                  ego, ego_lane, ego_s, obstacles, idm, dt, lateral_step, xy_out, yaw_out, yaw_rate_out, pose_out, brake_s):
    """One tick of all vehicles: leaders, stop points, obstacles, IDM, motion along lanes.

    Updates ``lane, s, speed, next_lane, wait_s, why`` and ``light_clock`` (per light: its
    state and how long it has been in it) in place, writes the new poses into ``xy_out, yaw_out,
    yaw_rate_out`` and returns the gap (m) to what each vehicle followed (inf when free).
    ``wait_s`` is the time each vehicle has spent as the head of its lane before a junction
    connector, competing for it. ``idm`` = [a_max, b_comf, b_max, s0, time_gap, delta];
    ``ego`` (E, 6) with ``ego_lane``, ``ego_s`` (E,) as in ``BackgroundTraffic.step``."""
    a_max, b_comf, b_max, s0, time_gap, delta = idm[0], idm[1], idm[2], idm[3], idm[4], idm[5]
    for k in range(light_state.shape[0]):
        if light_clock[k, 0] == light_state[k]:
            light_clock[k, 1] += dt
        else:  # a change seen (the first state seen: in it since who knows when)
            light_clock[k, 1] = dt if light_clock[k, 0] >= 0.0 else np.inf
            light_clock[k, 0] = light_state[k]
    inv_2sqrt_ab = 1.0 / (2.0 * math.sqrt(a_max * b_comf))
    n = lane.shape[0]
    num_lanes = lane_len.shape[0]
    num_egos = ego.shape[0]
    order, _, ego_of = _lane_order(lane, s, ego_lane, ego_s, perm)
    total = order.shape[0]
    sorted_lane = np.empty(total, dtype=np.int64)
    for r in range(total):
        i = order[r]
        sorted_lane[r] = lane[i] if i < n else ego_lane[ego_of[i - n]]
    nxt_same = -np.ones(total, dtype=np.int64)
    first_on = -np.ones(num_lanes, dtype=np.int64)
    # room that the vehicles in a junction (or past its stop line) still need on their exit lane
    demand = np.zeros(num_lanes)
    for r in range(total):
        i = order[r]
        li = sorted_lane[r]
        if r == 0 or sorted_lane[r - 1] != li:
            first_on[li] = i
        if r + 1 < total and sorted_lane[r + 1] == li:
            nxt_same[i] = order[r + 1]
        if is_conn[li]:
            demand[successors[li, 0]] += (length[i] if i < n else ego[ego_of[i - n], 4]) + s0
        elif i < n and next_lane[i] >= 0 and is_conn[next_lane[i]] and lane_len[li] - s[i] - 0.5 * length[i] - 0.5 <= -0.5:
            demand[successors[next_lane[i], 0]] += length[i] + s0
    # room left at the start of each lane for one more vehicle from the junction before it: up
    # to the rear of its last vehicle where that one would stop braking comfortably, less
    # what the vehicles in the junction headed for the lane need
    room = lane_len - demand
    for x in range(num_lanes):
        f = first_on[x]
        if f >= 0:
            if f < n:
                room[x] = s[f] - 0.5 * length[f] + speed[f] * speed[f] / (2.0 * b_comf) - demand[x]
            else:
                e = ego_of[f - n]
                room[x] = ego_s[e] - 0.5 * ego[e, 4] + ego[e, 3] * ego[e, 3] / (2.0 * b_comf) - demand[x]
    stop_of = _stop_points(lane, s, speed, cruise, length, next_lane, wait_s, rnd, light_clock, first_on, nxt_same, room, ego_of,
                           lane_len, lane_light, is_conn, conflicts, zones, turn_delay, lane_vmax, successors, num_succ,
                           light_state, ego, ego_s, idm, dt)
    gaps = np.empty(n)
    path_idx = np.empty(PATH_BUFFER, np.int64)  # the way ahead of the vehicle at hand (_path_points)
    path_d = np.empty(PATH_BUFFER)
    far_idx = np.empty(PATH_BUFFER, np.int64)  # ... and through the junction ahead of it
    far_d = np.empty(PATH_BUFFER)
    for i in range(n):
        li = lane[i]
        rem = lane_len[li] - s[i]
        gap = np.inf
        lead_v = 0.0
        cause = WHY_FREE
        j = nxt_same[i]
        if j >= 0:
            cause = WHY_LEADER
            if j < n:
                gap = s[j] - s[i] - 0.5 * (length[j] + length[i])
                lead_v = speed[j]
            else:
                e = ego_of[j - n]
                gap = ego_s[e] - s[i] - 0.5 * (ego[e, 4] + length[i])
                lead_v = ego[e, 3]
        else:
            # the first vehicle on the next lanes (as far as the way on is known: through
            # lanes with one successor, connectors and bends)
            nl = next_lane[i]
            extra = rem
            for depth in range(3):
                if nl < 0:
                    break
                f = first_on[nl]
                if f >= 0:
                    cause = WHY_LEADER_AHEAD
                    if f < n:
                        gap = extra + s[f] - 0.5 * (length[f] + length[i])
                        lead_v = speed[f]
                    else:
                        e = ego_of[f - n]
                        gap = extra + ego_s[e] - 0.5 * (ego[e, 4] + length[i])
                        lead_v = ego[e, 3]
                    break
                extra += lane_len[nl]
                if num_succ[nl] != 1 or extra > LOOKAHEAD_M:
                    break
                nl = successors[nl, 0]
        # stop points: lights, a full exit, yielding at junctions (see _stop_points)
        to_line = rem - 0.5 * length[i] - 0.5
        if stop_of[i] != WHY_FREE:
            g = max(to_line, 0.0)
            lt = lane_light[li]
            if stop_of[i] == WHY_YIELD and lt >= 0 and (
                    to_line <= -0.5 or _passes_before_red(to_line, speed[i], a_max, lane_vmax[li], light_state[lt], light_clock[lt, 1])):
                # a head waiting for its turn at a light pulls forward past the stop line, to
                # the edge of the junction (staying on its lane), and may go later on red
                g = max(to_line + 0.5 + min(PULL_IN_M, max(0.5 * length[i] - 0.5, 0.0)) + s0, 0.0)
            if g < gap:
                gap = g
                lead_v = 0.0
                cause = stop_of[i]
        # obstacles on the way ahead: the egos (exact boxes along the lanes it will follow)
        # and the pedestrians on the road (a band along them)
        reach = 8.0 + 2.0 * speed[i]
        n_path = -1  # the way ahead, listed when the first obstacle is near enough
        # a head before a junction that it can still stop for keeps it clear of standing egos
        nl = next_lane[i]
        through = -1.0
        if (nxt_same[i] < 0 and nl >= 0 and is_conn[nl] and not is_conn[li] and to_line > -0.5
                and to_line >= speed[i] * speed[i] / (2.0 * b_comf)):
            through = to_line + 0.5 + length[i] + lane_len[nl]  # its rear out of the connector
        n_far = -1
        box_hl, box_hw = 0.5 * length[i] + 0.3, 0.5 * width[i] + 0.3 + abs(lateral[i])  # its box, a little larger
        for k in range(num_egos + obstacles.shape[0]):
            if k < num_egos:
                ox, oy = ego[k, 0], ego[k, 1]
            else:
                ox, oy = obstacles[k - num_egos, 0], obstacles[k - num_egos, 1]
            dx = ox - xy[i, 0]
            dy = oy - xy[i, 1]
            clear = k < num_egos and through > 0.0 and ego[k, 3] < CLEAR_JUNCTION_MPS
            far = max(reach, through) if clear else reach
            if dx * dx + dy * dy >= (far + 6.0) * (far + 6.0):
                continue
            if k < num_egos and math.cos(yaw[i]) * dx + math.sin(yaw[i]) * dy < -0.5 * length[i]:
                continue  # an ego behind it
            if n_path < 0:
                n_path = _path_points(li, s[i], next_lane[i], reach, lane_len, lane_start, lane_num_points, lane_step, successors,
                                      num_succ, path_idx, path_d)
            if k < num_egos:
                # its own box, a little larger (barely, for an ego standing still), slid along
                # its way until it meets the ego's
                hl, hw = box_hl, box_hw
                if ego[k, 3] < CLEAR_JUNCTION_MPS:
                    hl, hw = 0.5 * length[i] + STANDING_EGO_MARGIN_M, 0.5 * width[i] + STANDING_EGO_MARGIN_M + abs(lateral[i])
                g = _path_box_hit(path_idx, path_d, n_path, hl, hw, ox, oy, ego[k, 2], 0.5 * ego[k, 4], 0.5 * ego[k, 5], points, point_yaw)
                if clear:
                    gj = g
                    if gj == np.inf and through > reach:
                        if n_far < 0:
                            n_far = _path_points(li, s[i], nl, through, lane_len, lane_start, lane_num_points, lane_step,
                                                 successors, num_succ, far_idx, far_d)
                        gj = _path_box_hit(far_idx, far_d, n_far, box_hl, box_hw, ox, oy, ego[k, 2], 0.5 * ego[k, 4], 0.5 * ego[k, 5],
                                           points, point_yaw)
                    if gj < np.inf and gj > to_line:
                        g = min(g, max(to_line, 0.0))  # wait at the line, not in the junction
            else:
                d = _along_path(path_idx, path_d, n_path, ox, oy, 0.5 * width[i] + 0.9 + 0.3 + abs(lateral[i]), points)
                g = max(d - 0.5 * length[i] - 0.9, 0.0)
            if g < gap:
                gap = g
                lead_v = 0.0
                cause = WHY_OBSTACLE
        # IDM
        nl = next_lane[i]
        nl0 = nl if nl >= 0 else li
        vn = lane_vmax[nl0]
        v0 = min(cruise[i] * lane_vmax[li], math.sqrt(vn * vn + 4.0 * max(to_line, 0.0)))
        v0 = max(v0, 0.5)
        v = speed[i]
        r = v / v0
        free = r * r * r * r if delta == 4.0 else r**delta
        acc = a_max * (1.0 - free)
        if gap < np.inf:
            s_star = s0 + max(0.0, v * time_gap + v * (v - lead_v) * inv_2sqrt_ab)
            q = s_star / max(gap, 0.1)
            acc -= a_max * q * q
        acc = min(max(acc, -b_max), a_max)
        if brake_s[i] > 0.0:  # a scripted emergency stop (``brake_hard``)
            acc = -b_max
            brake_s[i] = max(brake_s[i] - dt, 0.0)
        new_v = max(v + acc * dt, 0.0)
        s[i] += 0.5 * (v + new_v) * dt
        speed[i] = new_v
        gaps[i] = gap
        why[i] = cause
        # lane transitions, choosing the lane after next at random
        for _ in range(3):
            if s[i] < lane_len[lane[i]]:
                break
            if next_lane[i] < 0:
                s[i] = lane_len[lane[i]]
                speed[i] = 0.0
                break
            s[i] -= lane_len[lane[i]]
            lane[i] = next_lane[i]
            next_lane[i] = _pick_successor(successors, num_succ, lane[i], rnd[i])
            wait_s[i] = 0.0
    # the lateral offset left by a lane change fades towards the new lane's centre
    for i in range(n):
        if lateral[i] > 0.0:
            lateral[i] = max(lateral[i] - lateral_step, 0.0)
        elif lateral[i] < 0.0:
            lateral[i] = min(lateral[i] + lateral_step, 0.0)
    _lane_poses(lane, s, lateral, lane_start, lane_num_points, lane_step, points, point_yaw, yaw, dt, xy_out, yaw_out, yaw_rate_out, False, pose_out)
    return gaps


@numba.njit(cache=True)
def _lane_poses(lane, s, lateral, lane_start, lane_num_points, lane_step, points, point_yaw, prev_yaw, dt, xy, yaw, yaw_rate, first, pose):
    """World poses of vehicles at arc length ``s`` (plus lateral offset) of their lanes: the
    position and the heading are both interpolated between the lane's points (a heading held
    from one point to the next would swing the ends of a long vehicle on a bend, between
    points, outside where ``_path_box_hit`` saw them)."""
    for i in range(lane.shape[0]):
        li = lane[i]
        u = s[i] / lane_step[li]
        k = min(max(int(u), 0), lane_num_points[li] - 2)
        f = min(max(u - k, 0.0), 1.0)
        p = lane_start[li] + k
        dh = point_yaw[p + 1] - point_yaw[p]
        h = point_yaw[p] + ((dh + np.pi) % (2.0 * np.pi) - np.pi) * f  # turning smoothly from point to point
        h = (h + np.pi) % (2.0 * np.pi) - np.pi
        x = points[p, 0] + (points[p + 1, 0] - points[p, 0]) * f
        y = points[p, 1] + (points[p + 1, 1] - points[p, 1]) * f
        if lateral[i] != 0.0:
            x -= lateral[i] * np.sin(h)
            y += lateral[i] * np.cos(h)
        xy[i, 0] = x
        xy[i, 1] = y
        if first:
            yaw_rate[i] = 0.0
        else:
            d = h - prev_yaw[i]
            d = (d + np.pi) % (2.0 * np.pi) - np.pi
            yaw_rate[i] = d / dt
        yaw[i] = h
        pose[i, 0], pose[i, 1], pose[i, 2] = x, y, h
