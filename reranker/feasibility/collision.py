"""Collision model of the checker: coal convex geometry, capsule bounds, swept-motion bounds.

Exact distances are coal's (GJK/EPA) between convex shapes: every URDF collision mesh is
replaced by its convex hull (as MuJoCo collides meshes), primitives stay as they are. Each
robot geometry is also bounded by a capsule fitted to its vertices; the capsule distance is a
lower bound on the exact one and is computed for all configurations at once:

    lb_self(g, h)  = dist(segment_g, segment_h) - r_g - r_h
    lb_scene(g, o) = max_faces min(sd_f(a_g), sd_f(b_g)) - r_g     sd_f: signed distance to a face plane of o's box

so coal only runs where a bound is below the collision horizon. Between two configurations
joined by a joint-linear segment, a point of geometry g moves at most
``mu_g = sum_j |dq_j| rho_jg`` (rho_jg: bound on its distance from joint j's axis), and the
segment is free for a pair whose distances at the ends satisfy ``d_a + d_b > mu_g + mu_h``
(Schwarzer, Saha, Latombe 2005).
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from reranker.feasibility.scene import StaticScene
from reranker.kinematics import BatchKinematics
from reranker.robots import Robot

_EPS = 1e-12


def _vertices(geometry) -> np.ndarray:
    if isinstance(geometry, coal.Box):
        h = np.asarray(geometry.halfSide)
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    if isinstance(geometry, coal.Convex) or hasattr(geometry, "points"):
        return np.asarray(geometry.points())
    geometry.computeLocalAABB()
    lo, hi = np.asarray(geometry.aabb_local.min_), np.asarray(geometry.aabb_local.max_)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def convex_geometry(geometry):
    """The coal shape the checker collides: the convex hull of a mesh, a primitive unchanged."""
    if isinstance(geometry, coal.BVHModelBase):
        geometry.buildConvexHull(True, "Qt")
        return geometry.convex
    return geometry


def fit_capsule(V: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Capsule ``(a, b, r)`` containing the points ``V (M, 3)``: axis = principal direction, ends pulled in.

    With s_v the axial coordinate and rho_v the radial distance of vertex v, r = max rho_v and the low
    end moves in by ``h = min_v (s_v - s_min + sqrt(r^2 - rho_v^2))`` (likewise the high end).
    """
    c = V.mean(axis=0)
    u = np.linalg.svd(V - c, full_matrices=False)[2][0]  # principal axis (3,)
    s = (V - c) @ u  # (M,)
    rho = np.linalg.norm((V - c) - s[:, None] * u, axis=1)
    r = float(rho.max())
    slack = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
    lo = min(float(np.min(s - s.min() + slack)) + s.min(), float(s.mean()))
    hi = max(float(np.max(s - s.max() - slack)) + s.max(), lo)
    return c + lo * u, c + hi * u, r


def segment_distance(p1, q1, p2, q2) -> np.ndarray:
    """Distance between segments [p1, q1] and [p2, q2], arrays ``(3, ...)``; Ericson's closest points."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2

    def dot(x, y):
        return np.einsum("i...,i...->...", x, y)

    a, e, b, c, f = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r)
    denom = a * e - b * b
    s = np.where(denom > _EPS, np.clip((b * f - c * e) / np.maximum(denom, _EPS), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.maximum(e, _EPS)
    s = np.where(t < 0.0, np.clip(-c / np.maximum(a, _EPS), 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / np.maximum(a, _EPS), 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    gap = p1 + s * d1 - p2 - t * d2
    return np.sqrt(dot(gap, gap))


class CollisionModel:
    """Robot geometry (convex + capsule) and scene obstacles, with the pairs to check.

    Attributes:
        self_pairs: ``(P, 2)`` geometry indices of the SRDF-kept self-collision pairs.
        scene_pairs: ``(S, 2)`` (geometry, obstacle) pairs; geometry fixed to the base is left out
            (the robot is mounted on the table).
    """

    def __init__(self, robot: Robot, scene: StaticScene) -> None:
        self.robot, self.scene = robot, scene
        self.kin = BatchKinematics(robot.model, robot.ee_frame_id)
        gm = robot.geom_model
        self.joints, self.shapes, self.local, self.caps, self.radii, self.reach = [], [], [], [], [], []
        for g in gm.geometryObjects:
            shape = convex_geometry(g.geometry)
            V = _vertices(shape) @ g.placement.rotation.T + g.placement.translation  # (M, 3) in the joint frame
            R_al, p_al = self.kin.local_in_aligned(g.parentJoint, g.placement)
            Ra = self.kin.Ra[g.parentJoint]
            a, b, r = fit_capsule(V)
            self.joints.append(int(g.parentJoint))
            self.shapes.append(shape)
            self.local.append((R_al, p_al))
            self.caps.append((Ra.T @ a, Ra.T @ b))
            self.radii.append(r)
            self.reach.append(float(np.linalg.norm(V, axis=1).max()))
        self.radii = np.array(self.radii)  # (G,)
        # one capsule per body (all geometry on one joint) for the first, coarse pass
        self.bodies = sorted(set(self.joints))
        self.body_of = np.array([self.bodies.index(j) for j in self.joints])  # (G,)
        self.body_caps, self.body_radii = [], []
        for j in self.bodies:
            V = np.vstack([_vertices(self.shapes[g]) @ gm.geometryObjects[g].placement.rotation.T
                           + gm.geometryObjects[g].placement.translation
                           for g in range(len(self.joints)) if self.joints[g] == j])
            a, b, r = fit_capsule(V)
            self.body_caps.append((self.kin.Ra[j].T @ a, self.kin.Ra[j].T @ b))
            self.body_radii.append(r)
        self.body_radii = np.array(self.body_radii)
        self.self_pairs = np.array([[cp.first, cp.second] for cp in gm.collisionPairs], dtype=int).reshape(-1, 2)
        moving = [g for g, j in enumerate(self.joints) if j > 0]
        self.scene_pairs = np.array([[g, o] for g in moving for o in range(len(scene.obstacles))], dtype=int).reshape(-1, 2)
        self._init_boxes()
        self._init_motion_radii()
        self.req, self.res = coal.DistanceRequest(), coal.DistanceResult()
        self.obstacle_tf = [coal.Transform3s(o.T_base_obstacle.rotation, o.T_base_obstacle.translation)
                            for o in scene.obstacles]

    def _init_boxes(self) -> None:
        """Face planes ``n . x <= c`` of each obstacle's bounding box: normals (O, 6, 3), offsets (O, 6)."""
        normals, offsets = [], []
        for o in self.scene.obstacles:
            o.geometry.computeLocalAABB()
            lo, hi = np.asarray(o.geometry.aabb_local.min_), np.asarray(o.geometry.aabb_local.max_)
            R, p = o.T_base_obstacle.rotation, o.T_base_obstacle.translation
            n = np.concatenate([R.T, -R.T])  # (6, 3) outward normals in the base frame
            c = np.concatenate([hi + R.T @ p, -lo - R.T @ p])  # (6,)
            normals.append(n)
            offsets.append(c)
        self.box_n = np.array(normals).reshape(-1, 6, 3)
        self.box_c = np.array(offsets).reshape(-1, 6)

    def _init_motion_radii(self) -> None:
        """``rho (G, nq)``: bound on the distance of geometry g from joint j's axis (0 if j does not move g)."""
        model = self.robot.model
        G, nq = len(self.joints), self.robot.nq
        self.rho = np.zeros((G, nq))
        for g, jg in enumerate(self.joints):
            k, chain = jg, 0.0
            while k > 0:
                self.rho[g, k - 1] = chain + self.reach[g]
                chain += float(np.linalg.norm(model.jointPlacements[k].translation))
                k = int(model.parents[k])
        self.prismatic = np.array(self.kin.prismatic)

    def geometry_placements(self, oR: list, op: list) -> list[tuple[np.ndarray, np.ndarray]]:
        """``oMg`` per geometry: (R (3, 3, B), p (3, B))."""
        return [self.kin.compose(oR[j], op[j], *loc) for j, loc in zip(self.joints, self.local, strict=True)]

    @staticmethod
    def _ends(oR, op, joints, caps, cols):
        """Capsule end points in the base frame: A, B ``(3, K, b)`` for capsules on ``joints``."""
        A = np.stack([op[j][:, cols] + np.einsum("ijb,j->ib", oR[j][:, :, cols], a) for j, (a, _) in zip(joints, caps, strict=True)], 1)
        Bq = np.stack([op[j][:, cols] + np.einsum("ijb,j->ib", oR[j][:, :, cols], b) for j, (_, b) in zip(joints, caps, strict=True)], 1)
        return A, Bq

    def _capsule_bounds(self, A, Bq, radii, pairs, scene_pairs):
        """Self ``(P, b)`` and scene ``(S, b)`` bounds for capsules ``A, B (3, K, b)``, ``radii (K,)``."""
        g1, g2 = pairs[:, 0], pairs[:, 1]
        lb_self = segment_distance(A[:, g1], Bq[:, g1], A[:, g2], Bq[:, g2]) - (radii[g1] + radii[g2])[:, None]
        g, o = scene_pairs[:, 0], scene_pairs[:, 1]
        n, c = self.box_n[o], self.box_c[o]  # (S, 6, 3), (S, 6)
        sd_a = np.matmul(n, A[:, g].transpose(1, 0, 2)) - c[..., None]  # (S, 6, b)
        sd_b = np.matmul(n, Bq[:, g].transpose(1, 0, 2)) - c[..., None]
        return lb_self, np.minimum(sd_a, sd_b).max(axis=1) - radii[g][:, None]

    def lower_bounds(self, oR: list, op: list, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        """Capsule lower bounds [m] on the exact distances: self ``(P, B)``, scene ``(S, B)``.

        First one capsule per body for every configuration; the per-geometry capsules only for the
        configurations where a body bound is below ``horizon`` (a body capsule contains its geometry,
        so its bound is a valid, looser bound for every geometry pair under it).
        """
        B = op[0].shape[1]
        cols = np.arange(B)
        A, Bq = self._ends(oR, op, self.bodies, self.body_caps, cols)
        bp = self.body_of[self.self_pairs]  # (P, 2) body pairs
        bs = np.column_stack([self.body_of[self.scene_pairs[:, 0]], self.scene_pairs[:, 1]]).reshape(-1, 2)
        ubp, inv_p = np.unique(bp, axis=0, return_inverse=True)
        ubs, inv_s = np.unique(bs, axis=0, return_inverse=True)
        body_self, body_scene = self._capsule_bounds(A, Bq, self.body_radii, ubp.reshape(-1, 2), ubs.reshape(-1, 2))
        lb_self, lb_scene = body_self[inv_p.ravel()], body_scene[inv_s.ravel()]  # (P, B), (S, B)
        # refine, per body pair, only the configurations where that body pair is near
        for k in range(len(ubp) if bp.size else 0):
            near = np.flatnonzero(body_self[k] < horizon)
            pairs = np.flatnonzero(inv_p.ravel() == k)
            if near.size:
                g = np.unique(self.self_pairs[pairs])
                A, Bq = self._ends(oR, op, [self.joints[i] for i in g], [self.caps[i] for i in g], near)
                local = np.searchsorted(g, self.self_pairs[pairs])
                fine = segment_distance(A[:, local[:, 0]], Bq[:, local[:, 0]], A[:, local[:, 1]], Bq[:, local[:, 1]])
                fine -= (self.radii[self.self_pairs[pairs, 0]] + self.radii[self.self_pairs[pairs, 1]])[:, None]
                lb_self[np.ix_(pairs, near)] = np.maximum(lb_self[np.ix_(pairs, near)], fine)
        for k in range(len(ubs) if bs.size else 0):
            near = np.flatnonzero(body_scene[k] < horizon)
            pairs = np.flatnonzero(inv_s.ravel() == k)
            if near.size:
                g = self.scene_pairs[pairs, 0]
                A, Bq = self._ends(oR, op, [self.joints[i] for i in g], [self.caps[i] for i in g], near)
                _, fine = self._capsule_bounds(A, Bq, self.radii[g], np.zeros((0, 2), dtype=int),
                                               np.column_stack([np.arange(len(g)), self.scene_pairs[pairs, 1]]))
                lb_scene[np.ix_(pairs, near)] = np.maximum(lb_scene[np.ix_(pairs, near)], fine)
        return lb_self, lb_scene

    def exact_self(self, pair: int, place: list, b: int) -> float:
        """coal distance [m] of self pair ``pair`` at batch column ``b`` (negative = penetration)."""
        g1, g2 = self.self_pairs[pair]
        return self._distance(self.shapes[g1], self._tf(place[g1], b), self.shapes[g2], self._tf(place[g2], b))

    def exact_scene(self, pair: int, place: list, b: int) -> float:
        g, o = self.scene_pairs[pair]
        return self._distance(self.shapes[g], self._tf(place[g], b), self.scene.obstacles[o].geometry, self.obstacle_tf[o])

    @staticmethod
    def _tf(placement, b: int) -> coal.Transform3s:
        R, p = placement
        return coal.Transform3s(np.ascontiguousarray(R[:, :, b]), np.ascontiguousarray(p[:, b]))

    def _distance(self, s1, tf1, s2, tf2) -> float:
        self.res.clear()
        return float(coal.distance(s1, tf1, s2, tf2, self.req, self.res))

    def motion_bounds(self, dq: np.ndarray) -> np.ndarray:
        """``mu (G, S)`` [m] for joint steps ``dq (S, nq)``: ``mu_g = sum_j |dq_j| rho_jg`` (+ |dq_j| if prismatic)."""
        adq = np.abs(dq)
        return self.rho @ adq.T + (self.rho > 0)[:, self.prismatic] @ adq[:, self.prismatic].T

    def pin_geometry(self) -> tuple[pin.GeometryModel, int]:
        """A ``pin.GeometryModel`` with the convex shapes, the obstacles and every checked pair (reference use).

        Returns the model and the number of self pairs (they come first, then the scene pairs).
        """
        gm = pin.GeometryModel()
        for go, shape in zip(self.robot.geom_model.geometryObjects, self.shapes, strict=True):
            gm.addGeometryObject(pin.GeometryObject(go.name, go.parentJoint, go.parentFrame, go.placement, shape))
        base = gm.ngeoms
        for o in self.scene.obstacles:
            gm.addGeometryObject(pin.GeometryObject(f"scene/{o.name}", 0, 0, o.T_base_obstacle, o.geometry))
        for g1, g2 in self.self_pairs:
            gm.addCollisionPair(pin.CollisionPair(int(g1), int(g2)))
        for g, o in self.scene_pairs:
            gm.addCollisionPair(pin.CollisionPair(int(g), base + int(o)))
        return gm, len(self.self_pairs)
