"""Collision model of the checker: coal convex geometry, capsule bounds, swept-motion bounds.

Exact distances are coal's (GJK/EPA) between convex shapes: every URDF collision mesh is
replaced by its convex hull (as MuJoCo collides meshes), primitives stay as they are. Each
robot geometry is also bounded by a capsule fitted to its vertices; the capsule distance is a
lower bound on the exact one and is computed for all configurations at once:

    lb_self(g, h)  = dist(segment_g, segment_h) - r_g - r_h
    lb_scene(g, o) = max_faces min(sd_f(a_g), sd_f(b_g)) - r_g     sd_f: signed distance to a face plane of o's box

so coal only runs where a bound is below the collision horizon. Between two configurations
joined by a joint-linear segment, a point of geometry g moves at most
``mu_g = sum_j |dq_j| rho_jg`` (rho_jg: bound on its distance from joint j's axis), so a pair's
distance inside the segment is at least ``(d_a + d_b - mu_g - mu_h) / 2`` (Schwarzer, Saha, Latombe
2005): the segment keeps the margin for the pair when ``d_a + d_b - mu_g - mu_h > 2 margin``.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from reranker.feasibility.scene import StaticScene
from reranker.robots import Robot

_EPS = 1e-12


def _kernels():
    """``reranker.feasibility.bounds_kernel``, imported (and compiled) on first use: importing the checker loads
    no numba (as ``reranker.ik``)."""
    from reranker.feasibility import bounds_kernel

    return bounds_kernel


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
    d1, d2 = q1 - p1, q2 - p2
    return _segment_distance(p1, d1, p2, d2, _dot(d1, d1), _dot(d2, d2), axis=0)


def _dot(x, y, axis=0):
    return np.einsum("i...,i...->...", x, y) if axis == 0 else np.einsum("ki...,ki...->k...", x, y)


def _segment_distance(p1, d1, p2, d2, a, e, axis=0) -> np.ndarray:
    """``segment_distance`` of ``[p1, p1 + d1]`` and ``[p2, p2 + d2]`` with the squared lengths ``a = |d1|^2``,
    ``e = |d2|^2`` given (constant for rigid capsules). Components on ``axis`` 0, or on axis 1 of
    ``(K, 3, ...)`` arrays with ``a, e`` broadcasting against ``(K, ...)``."""
    r = p1 - p2
    b, c, f = _dot(d1, d2, axis), _dot(d1, r, axis), _dot(d2, r, axis)
    denom = a * e - b * b
    inv_a, inv_e = 1.0 / np.maximum(a, _EPS), 1.0 / np.maximum(e, _EPS)
    s = b * f
    s -= c * e
    s /= np.maximum(denom, _EPS)
    np.clip(s, 0.0, 1.0, out=s)
    s[denom <= _EPS] = 0.0
    t = b * s
    t += f
    t *= inv_e
    lo, hi = t < 0.0, t > 1.0
    if lo.any():
        s = np.where(lo, np.clip(-c * inv_a, 0.0, 1.0), s)
    if hi.any():
        s = np.where(hi, np.clip((b - c) * inv_a, 0.0, 1.0), s)
    np.clip(t, 0.0, 1.0, out=t)
    ex = np.expand_dims
    gap = r
    gap += ex(s, axis) * d1
    gap -= ex(t, axis) * d2
    return np.sqrt(_dot(gap, gap, axis))


class _Capsules:
    """Capsules fixed to joint frames: ``joints (K,)``, local end ``a (K, 3)`` and axis ``d = b - a (K, 3)``
    (aligned frame), radii ``(K,)``, squared lengths ``(K,)``."""

    def __init__(self, joints, caps, radii) -> None:
        self.joints = np.asarray(joints, dtype=int)
        self.a = np.array([c[0] for c in caps], dtype=np.float64).reshape(-1, 3)
        self.d = np.array([c[1] - c[0] for c in caps], dtype=np.float64).reshape(-1, 3)
        self.radii = np.asarray(radii, dtype=float)
        self.length2 = np.einsum("ki,ki->k", self.d, self.d)


class CollisionModel:
    """Robot geometry (convex + capsule) and scene obstacles, with the pairs to check.

    Attributes:
        self_pairs: ``(P, 2)`` geometry indices of the SRDF-kept self-collision pairs.
        scene_pairs: ``(S, 2)`` (geometry, obstacle) pairs; geometry fixed to the base is left out
            (the robot is mounted on the table).
    """

    def __init__(self, robot: Robot, scene: StaticScene) -> None:
        self.robot, self.scene = robot, scene
        self.kin = robot.kinematics  # the IK's instance (one per robot)
        gm = robot.geom_model
        self.joints, self.shapes, self.local, self.caps, self.reach = [], [], [], [], []
        radii: list[float] = []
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
            radii.append(r)
            self.reach.append(float(np.linalg.norm(V, axis=1).max()))
        self.radii = np.array(radii)  # (G,)
        # one capsule per body (all geometry on one joint): the coarse scene pass, and the groups of _init_pairs
        self.bodies = sorted(set(self.joints))
        self.body_of = np.array([self.bodies.index(j) for j in self.joints])  # (G,)
        self.body_caps, body_radii = [], []
        for j in self.bodies:
            a, b, r = self._fit_group([g for g in range(len(self.joints)) if self.joints[g] == j])
            self.body_caps.append((a, b))
            body_radii.append(r)
        self.body_radii = np.array(body_radii)
        self.self_pairs = np.array([[cp.first, cp.second] for cp in gm.collisionPairs], dtype=int).reshape(-1, 2)
        moving = [g for g, j in enumerate(self.joints) if j > 0]
        self.scene_pairs = np.array([[g, o] for g in moving for o in range(len(scene.obstacles))],
                                    dtype=int).reshape(-1, 2)
        self._init_boxes()
        self._init_motion_radii()
        self._init_pairs()
        self.hulls = [_vertices(shape) for shape in self.shapes]  # (M_g, 3) in the shape frame
        self._exact_hull = np.array([isinstance(sh, (coal.Box, coal.Convex)) for sh in self.shapes])
        # scene_distances_at's arrays: per geometry its joint, shape placement and hull; per obstacle its box
        counts = np.array([len(h) for h in self.hulls])
        self._faces = (np.asarray(self.joints, dtype=np.int64),
                       np.ascontiguousarray(np.array([loc[0] for loc in self.local]).reshape(-1, 3, 3)),
                       np.ascontiguousarray(np.array([loc[1] for loc in self.local]).reshape(-1, 3)),
                       np.ascontiguousarray(np.vstack(self.hulls), dtype=np.float64),
                       np.r_[0, np.cumsum(counts)].astype(np.int64),
                       *(np.ascontiguousarray(np.array([bf[k] for bf in self._box_frames], dtype=np.float64)
                                              .reshape((-1, 3, 3) if k == 0 else (-1, 3))) for k in range(4)))
        self._box_obstacle = np.array([isinstance(o.geometry, coal.Box) for o in scene.obstacles], dtype=bool)
        self.req, self.res = coal.DistanceRequest(), coal.DistanceResult()
        self.obstacle_tf = [coal.Transform3s(o.T_base_obstacle.rotation, o.T_base_obstacle.translation)
                            for o in scene.obstacles]

    def _init_boxes(self) -> None:
        """Each obstacle's bounding box: ``_box_frames`` (rotation, translation, lo, hi) in its own frame
        (``exact_scene_batch``), and its face planes ``n . x <= c`` in the base frame: normals ``box_n``
        (O, 6, 3), offsets ``box_c`` (O, 6)."""
        self._box_frames, normals, offsets = [], [], []
        for o in self.scene.obstacles:
            o.geometry.computeLocalAABB()
            lo, hi = np.asarray(o.geometry.aabb_local.min_), np.asarray(o.geometry.aabb_local.max_)
            R, p = np.asarray(o.T_base_obstacle.rotation), np.asarray(o.T_base_obstacle.translation)
            self._box_frames.append((R, p, lo, hi))
            normals.append(np.concatenate([R.T, -R.T]))  # (6, 3) outward normals in the base frame
            offsets.append(np.concatenate([hi + R.T @ p, -lo - R.T @ p]))  # (6,)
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
        # mu = rho_eff @ |dq| equals motion_bounds; summed per checked pair for the swept-motion test
        self.rho_eff = self.rho + (self.rho > 0) * self.prismatic[None, :]
        # A joint that moves both geometries of a self pair (an ancestor of, or the joint of, both) turns them
        # together, as one rigid body: their distance does not depend on it. In the frame of their deepest
        # common joint only the joints below it move either geometry, each point by at most sum_j |dq_j| rho_jg
        # over those joints, so the pair's motion bound leaves the common joints out (joint 1 alone took a
        # metre of motion bound off the pairs of link 1 with the wrist; the base's pairs keep every joint).
        shared = self.kin.support[np.asarray(self.joints)[self.self_pairs[:, 0]]] \
            & self.kin.support[np.asarray(self.joints)[self.self_pairs[:, 1]]]  # (P, nq) joints moving both
        self.rho_self = (self.rho_eff[self.self_pairs[:, 0]] + self.rho_eff[self.self_pairs[:, 1]]) \
            * ~shared  # (P, nq)
        self.rho_scene = self.rho_eff[self.scene_pairs[:, 0]]  # (S, nq)

    def geometry_placements(self, oR: list, op: list) -> list[tuple[np.ndarray, np.ndarray]]:
        """``oMg`` per geometry: (R (3, 3, B), p (3, B))."""
        return [self.kin.compose(oR[j], op[j], *loc) for j, loc in zip(self.joints, self.local, strict=True)]

    def _fit_group(self, geoms) -> tuple[np.ndarray, np.ndarray, float]:
        """Capsule (a, b in the aligned joint frame, r) around the convex shapes ``geoms`` of one joint."""
        gos = self.robot.geom_model.geometryObjects
        V = np.vstack([_vertices(self.shapes[g]) @ gos[g].placement.rotation.T + gos[g].placement.translation
                       for g in geoms])
        a, b, r = fit_capsule(V)
        Ra = self.kin.Ra[self.joints[geoms[0]]]
        return Ra.T @ a, Ra.T @ b, r

    def _init_pairs(self) -> None:
        """Capsule sets and index arrays of the broad phase (body pairs first, then geometry pairs).

        The coarse capsule of one side of a body pair holds only the geometries that side's pairs use
        (e.g. the hand and fingers, without link 7, against link 5): the body capsules (everything on
        one joint) are the groups 0..len(bodies)-1, the others are fitted on first use.
        """
        bp = self.body_of[self.self_pairs]  # (P, 2) body pairs
        bs = np.column_stack([self.body_of[self.scene_pairs[:, 0]], self.scene_pairs[:, 1]]).reshape(-1, 2)
        ubp, inv_p = np.unique(bp, axis=0, return_inverse=True)
        ubs, inv_s = np.unique(bs, axis=0, return_inverse=True)
        self._ubp, self._inv_p = ubp.reshape(-1, 2), inv_p.ravel()
        self._ubs, self._inv_s = ubs.reshape(-1, 2), inv_s.ravel()
        groups = {tuple(int(g) for g in np.flatnonzero(self.body_of == k)): k for k in range(len(self.bodies))}
        joints, caps, radii = list(self.bodies), list(self.body_caps), list(self.body_radii)

        def group(geoms) -> int:
            key = tuple(int(g) for g in np.unique(geoms))
            if key not in groups:
                a, b, r = self._fit_group(list(key))
                groups[key] = len(joints)
                joints.append(self.joints[key[0]])
                caps.append((a, b))
                radii.append(r)
            return groups[key]

        # per body pair: its group capsules, its geometry pairs and the geometries they use
        self._fine_self, pair_groups = [], []
        for k in range(len(self._ubp)):
            pairs = np.flatnonzero(self._inv_p == k)
            pair_groups.append((group(self.self_pairs[pairs, 0]), group(self.self_pairs[pairs, 1])))
            g = np.unique(self.self_pairs[pairs])
            self._fine_self.append((pairs, g, np.searchsorted(g, self.self_pairs[pairs])))
        self._pair_groups = np.array(pair_groups, dtype=int).reshape(-1, 2)
        self._fine_scene = [np.flatnonzero(self._inv_s == k) for k in range(len(self._ubs))]
        self.group_capsules = _Capsules(joints, caps, radii)
        # per body pair, the largest motion-bound coefficients of its pairs (mu_k >= every pair's mu)
        self.rho_body_self = np.array([self.rho_self[pairs].max(axis=0)
                                       for pairs, _, _ in self._fine_self]).reshape(-1, self.robot.nq)
        self.rho_body_scene = np.array([self.rho_scene[pairs].max(axis=0)
                                        for pairs in self._fine_scene]).reshape(-1, self.robot.nq)
        self.geom_capsules = _Capsules(self.joints, self.caps, self.radii)
        self._init_tables()

    def _init_tables(self) -> None:
        """The capsule table of the compiled bounds (``bounds_kernel``): the group capsules, then the geometry
        capsules (geometry g at ``_n_groups + g``); the index arrays of the body and geometry pairs into it."""
        caps = [self.group_capsules, self.geom_capsules]
        self._n_groups = len(self.group_capsules.joints)
        self._table = (np.concatenate([c.joints for c in caps]).astype(np.int64),
                       np.ascontiguousarray(np.concatenate([c.a for c in caps])),
                       np.ascontiguousarray(np.concatenate([c.d for c in caps])),
                       np.concatenate([c.radii for c in caps]), np.concatenate([c.length2 for c in caps]))
        self._boxes = (np.ascontiguousarray(self.box_n, dtype=np.float64),
                       np.ascontiguousarray(self.box_c, dtype=np.float64))
        ng = self._n_groups
        self._self_body = self._pair_groups[self._inv_p].astype(np.int64)  # (P, 2) per pair, its body pair's
        self._self_fine = (self.self_pairs + ng).astype(np.int64)  # (P, 2) per pair, its geometries' capsules
        self._scene_body = self._ubs[self._inv_s].astype(np.int64)  # (S, 2) (group capsule, obstacle)
        self._scene_fine = (self.scene_pairs[:, 0] + ng).astype(np.int64)  # (S,)

    def body_bounds(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coarse capsule bounds [m] for every configuration of ``F (nj+1, 3, 4, B)``: self ``(Kp, B)`` over
        the distinct body pairs (group capsules), scene ``(Ks, B)`` over the distinct (body, obstacle) pairs."""
        B = F.shape[-1]
        joint, a, d, r, len2 = self._table
        body_self, body_scene = np.empty((len(self._ubp), B)), np.empty((len(self._ubs), B))
        pg = self._pair_groups.astype(np.int64)
        if len(pg):
            _kernels().self_grid(F, pg[:, 0], pg[:, 1], joint, a, d, r, len2, body_self)
        ubs = self._ubs.astype(np.int64)
        if len(ubs):
            _kernels().scene_grid(F, ubs[:, 0], ubs[:, 1], joint, a, d, r, *self._boxes, body_scene)
        return body_self, body_scene

    def lower_bounds_from(self, F: np.ndarray, horizon: float, body=None) -> tuple[np.ndarray, np.ndarray]:
        """Capsule lower bounds [m] on the exact distances: self ``(P, B)``, scene ``(S, B)``, for stacked joint
        frames ``F (nj+1, 3, 4, B)`` (``BatchKinematics.transforms``); ``body``: ``body_bounds(F)`` if already
        computed. First one capsule per side of each body pair (around the geometries its pairs use) for every
        configuration; the per-geometry capsules only for the configurations where that bound is below
        ``horizon`` (a group capsule contains its geometry, so its bound is a valid, looser bound for every pair
        under it)."""
        body_self, body_scene = self.body_bounds(F) if body is None else body
        lb_self, lb_scene = body_self[self._inv_p], body_scene[self._inv_s]  # (P, B), (S, B)
        for lb, scene in ((lb_self, False), (lb_scene, True)):
            p, b = np.nonzero(lb < horizon)
            if p.size:  # the geometry capsules alone (no coarse pass: -inf), then the larger bound
                lb[p, b] = np.maximum(lb[p, b], self._entry_bounds(F, scene, p, b, -np.inf, fine_only=True))
        return lb_self, lb_scene

    def lower_bounds_at(self, F: np.ndarray, scene: bool, pairs: np.ndarray, cols: np.ndarray,
                        horizon: float) -> np.ndarray:
        """``lower_bounds_from`` entry by entry: the bound [m] on self (``scene`` False) or scene pair ``pairs[e]``
        at batch column ``cols[e]`` of ``F``, ``(E,)``. As there, the capsules of the pair's body pair (or
        (body, obstacle) pair) first, and the pair's own geometry capsules where that is below ``horizon``; for
        the bisection of the swept test, which needs only the pairs a stretch has not certified yet."""
        return self._entry_bounds(F, scene, np.asarray(pairs, dtype=np.int64), np.asarray(cols, dtype=np.int64),
                                  horizon)

    def _entry_bounds(self, F: np.ndarray, scene: bool, pairs: np.ndarray, cols: np.ndarray, horizon: float,
                      fine_only: bool = False) -> np.ndarray:
        """The compiled bounds of ``lower_bounds_at`` (``fine_only``: the geometry capsules alone)."""
        joint, a, d, r, len2 = self._table
        out = np.empty(len(pairs))
        pairs, cols = pairs.astype(np.int64, copy=False), cols.astype(np.int64, copy=False)
        if scene:
            fine = self._scene_fine[pairs]
            coarse = fine if fine_only else self._scene_body[pairs, 0]
            _kernels().scene_entries(F, cols, coarse, fine, self._scene_body[pairs, 1], horizon, joint, a, d, r,
                                        *self._boxes, out)
        else:
            fi, fj = self._self_fine[pairs, 0], self._self_fine[pairs, 1]
            ci, cj = (fi, fj) if fine_only else (self._self_body[pairs, 0], self._self_body[pairs, 1])
            _kernels().self_entries(F, cols, ci, cj, fi, fj, horizon, joint, a, d, r, len2, out)
        return out

    def exact_self(self, pair: int, place: list, b: int) -> float:
        """coal distance [m] of self pair ``pair`` at batch column ``b`` (negative = penetration)."""
        g1, g2 = self.self_pairs[pair]
        return self._distance(self.shapes[g1], self._tf(place[g1], b), self.shapes[g2], self._tf(place[g2], b))

    def exact_scene(self, pair: int, place: list, b: int) -> float:
        g, o = self.scene_pairs[pair]
        return self._distance(self.shapes[g], self._tf(place[g], b), self.scene.obstacles[o].geometry,
                              self.obstacle_tf[o])

    def exact_self_at(self, pair: int, F: np.ndarray, b: int) -> float:
        """``exact_self`` from the stacked joint frames ``F (nj+1, 3, 4, B)``."""
        g1, g2 = self.self_pairs[pair]
        return self._distance(self.shapes[g1], self._tf_at(g1, F, b), self.shapes[g2], self._tf_at(g2, F, b))

    def exact_scene_at(self, pair: int, F: np.ndarray, b: int) -> float:
        """``exact_scene`` from the stacked joint frames ``F (nj+1, 3, 4, B)``."""
        g, o = self.scene_pairs[pair]
        return self._distance(self.shapes[g], self._tf_at(g, F, b), self.scene.obstacles[o].geometry,
                              self.obstacle_tf[o])

    def exact_scene_batch(self, pairs: np.ndarray, cols: np.ndarray, F: np.ndarray) -> np.ndarray:
        """``exact_scene_at`` for many ``(pair, column)`` entries at once, ``(K,)`` [m].

        A robot geometry is a convex polytope (a hull or a box) and the obstacle a box: the box face whose
        plane separates them best gives ``d = max_f min_v sd_f(v)``, a lower bound on the distance (the box
        lies behind every face plane), and the distance itself when the vertex attaining it projects inside
        that face (then that projection is a point of the box at distance ``d``). Every entry certified
        this way (a hand above the table top) is computed in numpy; the others (penetration, closest
        feature an edge or corner, another obstacle shape) go to coal one by one.
        """
        pairs, cols = np.asarray(pairs, dtype=int), np.asarray(cols, dtype=int)
        out = np.full(len(pairs), np.nan)
        if not len(pairs):
            return out
        g_all, o_all = self.scene_pairs[pairs, 0], self.scene_pairs[pairs, 1]
        usable = self._exact_hull[g_all] & self._box_obstacle[o_all]
        n_obs = max(len(self.scene.obstacles), 1)
        key = np.where(usable, g_all * n_obs + o_all, -1)  # the (geometry, obstacle) group of each entry
        order = np.argsort(key, kind="stable")
        groups, starts = np.unique(key[order], return_index=True)
        for grp, todo in zip(groups, np.split(order, starts[1:]), strict=True):
            if grp < 0:  # not usable: coal below
                continue
            g, o = divmod(int(grp), n_obs)
            R_al, p_al = self.local[g]
            Ro, po, lo, hi = self._box_frames[o]
            V = self.hulls[g]  # (M, 3)
            for sel in np.array_split(todo, int(np.ceil(len(todo) / 1024))):
                M = F[self.joints[g]][..., cols[sel]].transpose(2, 0, 1)  # (k, 3, 4) aligned joint frames
                A = Ro.T @ M[:, :, :3] @ R_al  # (k, 3, 3) shape rotation in the box frame
                t = (M[:, :, :3] @ p_al + M[:, :, 3] - po) @ Ro  # (k, 3) shape origin in the box frame
                P = np.matmul(V, A.transpose(0, 2, 1)) + t[:, None]  # (k, M, 3) vertices in the box frame
                i_min, i_max = P.argmin(axis=1), P.argmax(axis=1)  # (k, 3)
                ar = np.arange(len(sel))[:, None]
                p_min, p_max = P[ar, i_min, np.arange(3)], P[ar, i_max, np.arange(3)]  # (k, 3)
                d_face = np.concatenate([p_min - hi, lo - p_max], axis=1)  # (k, 6): faces +x +y +z -x -y -z
                f = d_face.argmax(axis=1)
                d = d_face[ar[:, 0], f]
                v = np.where(f < 3, i_min[ar[:, 0], f % 3], i_max[ar[:, 0], f % 3])
                x = P[ar[:, 0], v]  # (k, 3) the vertex attaining d
                within = (x >= lo - 1e-12) & (x <= hi + 1e-12)
                within[ar[:, 0], f % 3] = True  # only the face's own plane coordinates must be inside
                ok = (d > 0.0) & within.all(axis=1)
                out[sel[ok]] = d[ok]
        for i in np.flatnonzero(np.isnan(out)):
            out[i] = self.exact_scene_at(int(pairs[i]), F, int(cols[i]))
        return out

    def scene_distances_at(self, pairs: np.ndarray, cols: np.ndarray, F: np.ndarray) -> np.ndarray:
        """``exact_scene_batch`` with its face test compiled (``bounds_kernel.box_faces``), ``(K,)`` [m]: the same
        rule (the face distance where it is certified, coal elsewhere), to rounding only (numpy's products go
        through BLAS), so for values that are only compared with the margin or used as lower bounds (the swept
        test's interior configurations); the distances a report states come from ``exact_scene_batch``."""
        pairs, cols = np.asarray(pairs, dtype=np.int64), np.asarray(cols, dtype=np.int64)
        out = np.full(len(pairs), np.nan)
        g, o = self.scene_pairs[pairs, 0], self.scene_pairs[pairs, 1]
        use = np.flatnonzero(self._exact_hull[g] & self._box_obstacle[o])
        if use.size:
            d, ok = np.empty(use.size), np.empty(use.size, dtype=np.bool_)
            _kernels().box_faces(F, cols[use], g[use].astype(np.int64), o[use].astype(np.int64), *self._faces,
                                    d, ok)
            out[use[ok]] = d[ok]
        for i in np.flatnonzero(np.isnan(out)):
            out[i] = self.exact_scene_at(int(pairs[i]), F, int(cols[i]))
        return out

    def _tf_at(self, g: int, F: np.ndarray, b: int) -> coal.Transform3s:
        M = F[self.joints[g], :, :, b]  # (3, 4) aligned joint frame
        R_al, p_al = self.local[g]
        return coal.Transform3s(M[:, :3] @ R_al, M[:, :3] @ p_al + M[:, 3])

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
