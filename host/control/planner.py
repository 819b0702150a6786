"""Collision-free paths among keep-out zones: a visibility graph (shapely geometry, networkx search).

Why a visibility graph and not a sampling planner (RRT, OMPL): the cellbot is a disc
moving in the plane among a few tens of circles and polygons, where the shortest
collision-free path is exactly a polyline through the grown obstacles' vertices. The
graph gives that path deterministically (no seed, no tuning), in milliseconds for the
obstacle counts of a field of view, with two well-kept libraries already used here.

Every zone is grown by the cellbot's radius plus a clearance (`clearance_um`) and the
union taken, so touching zones merge. Circles become polygons of `circle_sides` sides
circumscribing the grown circle (never inside it). Graph nodes are the start, the goal
and the vertices of the grown zones; an edge joins two nodes that see each other
(the segment does not enter a grown zone) and weighs its length; A* finds the path.

A start inside the clearance (flow or Brownian motion carried the cellbot there before
goto planned, or off its path before a replan) first leaves the grown zones by the
shortest way, so that a cellbot that is free is never refused. A start overlapping a zone
is an error, also for a replan mid-run: on the obstacle campaign, leaving from contact
instead kept a cellbot pressed against a cell by the flow for 70 s (the tightened problem
infeasible, the field off), where ending the run let it reach no goal but touch nothing more.
"""

from __future__ import annotations

import dataclasses
import math

import networkx as nx
import numpy as np
import shapely
import shapely.ops

from .constraints import Workspace

CLEARANCE_UM = 2.0  # planned paths keep this gap beyond the cellbot's radius
CIRCLE_SIDES = 24
VERTEX_SLACK_UM = 0.05  # nodes sit this far outside the grown zones, so edges along a face do not touch it


class PlanningError(ValueError):
    """No path: start or goal in a zone or outside the workspace, or the goal not reachable."""


def plan_path(
    start_um,
    goal_um,
    workspace: Workspace,
    *,
    clearance_um: float = CLEARANCE_UM,
    circle_sides: int = CIRCLE_SIDES,
) -> np.ndarray:
    """The shortest collision-free polyline (n, 2) from start to goal, start and goal included; a start
    inside the clearance leaves it first (module docstring)."""
    start, goal = (np.asarray(p, dtype=float) for p in (start_um, goal_um))
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        raise PlanningError(
            f"start {start.tolist()} or goal {goal.tolist()} is not finite; give positions in um"
        )
    grow = workspace.robot_radius_um + clearance_um
    zones = _grown_zones(workspace, grow, circle_sides)
    slack = None if zones is None else _grown_zones(workspace, grow + VERTEX_SLACK_UM, circle_sides)
    if zones is not None and zones.contains(shapely.Point(goal)):
        raise PlanningError(
            f"the goal ({goal[0]:.1f}, {goal[1]:.1f}) um is inside an obstacle (grown by the "
            f"cellbot's radius and {clearance_um:g} um clearance); choose a free goal"
        )
    if _overlaps_a_zone(start, workspace):
        raise PlanningError(
            f"the start ({start[0]:.1f}, {start[1]:.1f}) um is inside an obstacle (grown by the cellbot's "
            "radius); move the cellbot out of it first"
        )
    lead_in = []  # the way out of the grown zones, when the start is inside them
    if slack is not None and zones is not None and zones.contains(shapely.Point(start)):
        exit_point, _ = shapely.ops.nearest_points(slack.boundary, shapely.Point(start))
        lead_in, start = [start], np.array([exit_point.x, exit_point.y])
    for label, point in (("start", start), ("goal", goal)):
        if workspace.bounds_um is not None and not _inside_bounds(point, workspace.bounds_um, grow):
            raise PlanningError(
                f"the {label} ({point[0]:.1f}, {point[1]:.1f}) um is outside the workspace "
                f"{workspace.bounds_um} less the cellbot's radius; choose a {label} inside it"
            )
    nodes = [tuple(start), tuple(goal)]
    if zones is not None:
        for polygon in getattr(slack, "geoms", [slack]):
            for ring in [polygon.exterior, *polygon.interiors]:
                nodes += [
                    p
                    for p in ring.coords[:-1]
                    if workspace.bounds_um is None or _inside_bounds(p, workspace.bounds_um, grow)
                ]
    graph: nx.Graph[int] = nx.Graph()
    graph.add_nodes_from(range(len(nodes)))
    points = np.array(nodes)
    for i in range(len(nodes)):
        others = np.arange(i + 1, len(nodes))
        if not len(others):
            continue
        segments = shapely.linestrings(
            np.stack([np.repeat(points[i][None], len(others), 0), points[others]], 1)
        )
        visible = np.ones(len(others), bool) if zones is None else ~shapely.intersects(segments, zones)
        for j in others[visible]:
            graph.add_edge(i, int(j), weight=float(np.hypot(*(points[i] - points[j]))))
    try:
        route = nx.astar_path(
            graph, 0, 1, heuristic=lambda a, b: float(np.hypot(*(points[a] - points[b]))), weight="weight"
        )
    except nx.NetworkXNoPath:
        raise PlanningError(
            f"no collision-free path from ({start[0]:.1f}, {start[1]:.1f}) to ({goal[0]:.1f}, "
            f"{goal[1]:.1f}) um: the obstacles close it off; remove a keep-out zone or move the goal"
        ) from None
    return np.vstack([*lead_in, points[route]])


def _overlaps_a_zone(point: np.ndarray, workspace: Workspace) -> bool:
    """The cellbot's outline at `point` overlaps a keep-out zone (walls are the bounds check's)."""
    return bool(dataclasses.replace(workspace, bounds_um=None).clearance_um(point[None])[0] < 0)


def _grown_zones(workspace: Workspace, grow_um: float, sides: int):
    """The union of every keep-out zone grown by grow_um, or None when there are none."""
    quarter = max(1, sides // 4)
    circumscribe = 1.0 / math.cos(math.pi / (4 * quarter))  # buffer polygons lie inside the true circle
    shapes = [
        shapely.Point(c.center_um).buffer((c.radius_um + grow_um) * circumscribe, quad_segs=quarter)
        for c in workspace.circles
    ]
    shapes += [
        shapely.Polygon(p.vertices_um).buffer(grow_um * circumscribe, quad_segs=quarter)
        for p in workspace.polygons
    ]
    return shapely.unary_union(shapes) if shapes else None


def _inside_bounds(point, bounds_um, grow_um: float) -> bool:
    x0, y0, x1, y1 = bounds_um
    return x0 + grow_um <= point[0] <= x1 - grow_um and y0 + grow_um <= point[1] <= y1 - grow_um
