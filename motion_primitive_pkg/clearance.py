"""Clearance of G1's arms from the seat, the wall and the robot's own body (pure core).

A synthesized motion (Takano & Nakamura 2017, Eq. 27) knows only joint angles: nothing in
Psi keeps the hand out of the knee. This module measures and linearizes the distances that
do:

- **Geometry.** G1's collision model from example-robot-data (``pin.buildGeomFromUrdf``,
  COLLISION), every mesh replaced by its convex hull (what PyBullet collides too), plus the
  rubber hands (they have only a visual mesh: its hull) and the fingertip contact sphere.
  The scene adds the seat and the wall as boxes fixed in the world (:class:`SceneBoxes`,
  ``config/sim_bridge.yaml`` scene.seat / scene.wall).
- **Pairs.** Every arm link from the upper arm (``*_shoulder_yaw_link``) to the hand against
  the seat, the wall, the pelvis, thighs, shins, torso, head, and the other arm's links
  (:data:`ARM_LINKS`, :data:`BODY_LINKS`). The shoulder pitch / roll links sit on the torso
  by design and are left out.
- **Distances.** ``pin.computeDistances`` (coal GJK / EPA between convex shapes): signed,
  negative when the shapes overlap, with the witness points p1, p2 and the normal n.
- **Gradient.** With p1 and p2 moving with their links, the distance's gradient in the
  joint angles is ``n^T (J_2(p2) - J_1(p1))`` over the joint columns, with ``J(p)`` the
  translational Jacobian of a point fixed to its link
  (``pin.getJointJacobian(..., LOCAL_WORLD_ALIGNED)`` moved to p), the base held fixed (the
  seated pelvis): the linearization of the clearance term of
  :func:`motion_primitive_pkg.synthesis.synthesize`, as the touch goal is linearized by IK.

Lengths m, angles rad. Pure Pinocchio / coal / numpy: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from primitive_wbc import robot
from primitive_wbc.robot import HAND_CONTACT_LINK, g1_files, joint_names

#: The arm links the clearance covers, per side (upper arm to hand; the fingertip contact
#: sphere ``right_hand_contact`` belongs to the right hand).
ARM_CHAIN = (
    "shoulder_yaw_link",
    "elbow_link",
    "wrist_roll_link",
    "wrist_pitch_link",
    "wrist_yaw_link",
    "rubber_hand",
)
ARM_LINKS = {
    side: tuple(f"{side}_{n}" for n in ARM_CHAIN)
    + ((HAND_CONTACT_LINK,) if side == "right" else ())
    for side in ("left", "right")
}
#: The robot's own body the arms must keep clear of: the seated lap
#: (:data:`primitive_wbc.robot.LAP_LINKS`), the torso and the head.
BODY_LINKS = (*robot.LAP_LINKS, "torso_link", "head_link")
#: Links of the touching hand (right): with the wall they make the touch itself, so the
#: guarded approach (the creep onto the wall) leaves these pairs out.
TOUCH_HAND_LINKS = ("right_wrist_yaw_link", "right_rubber_hand", HAND_CONTACT_LINK)


#: m past the requirement up to which the clearance term's Gauss-Newton model holds a pair
#: (at requirement + this), so that an M-step does not push a nearby pair in unseen.
MODEL_BUFFER = 0.005
#: m past the margin up to which the clearance term computes exact distances (broad phase).
BROAD_PHASE = 0.01
#: Tolerance of coal's GJK / EPA, m.
GJK_TOLERANCE = 1e-9
#: rad^-2: weight of the joint-limit penalty ``(w / 2) sum (q - limit)^2`` of the joints
#: beyond their limits that :class:`ClearanceTerm` with ``bounds`` adds to its own
LIMIT_WEIGHT = 1.0e9
#: m: :func:`keep_clear` and :func:`project` stop once no pair falls shorter than this (the
#: Gauss-Newton model targets the requirement itself, which it approaches from below).
CONVERGED_SHORTFALL = 5e-4


@dataclass(frozen=True)
class SceneBoxes:
    """The seat and the wall as world boxes ``(x_min, x_max, y_min, y_max, z_min, z_max)``,
    m (defaults: ``config/sim_bridge.yaml`` scene.seat, scene.wall)."""

    seat: tuple[float, ...] = (-0.25, 0.26, -0.225, 0.225, 0.0, 0.3175)
    wall: tuple[float, ...] = (0.63, 0.73, -0.75, 0.75, 0.0, 1.5)

    def __post_init__(self) -> None:
        for name in ("seat", "wall"):
            b = np.asarray(getattr(self, name), float)
            if b.shape != (6,) or not np.all(np.isfinite(b)) or np.any(b[1::2] <= b[0::2]):
                raise ValueError(f"{name} box must be finite (x0, x1, y0, y1, z0, z1), x0 < x1...")

    @classmethod
    def from_sim_bridge(cls, scene: dict) -> SceneBoxes:
        """From sim_bridge's ``scene`` parameters (nested dict, ``load_params('sim_bridge')
        ['scene']``; a gap in the seat is ignored: the box spans the whole width)."""
        s, w = scene["seat"], scene["wall"]
        seat = (
            float(s["x_min"]),
            float(s["x_max"]),
            float(s["y"]) - 0.5 * float(s["width"]),
            float(s["y"]) + 0.5 * float(s["width"]),
            0.0,
            float(s["top"]),
        )
        wall = (
            float(w["x"]),
            float(w["x"]) + float(w["thickness"]),
            float(w["y"]) - 0.5 * float(w["width"]),
            float(w["y"]) + 0.5 * float(w["width"]),
            0.0,
            float(w["height"]),
        )
        return cls(seat=seat, wall=wall)


@dataclass(frozen=True)
class Clearance:
    """The smallest clearance over a trajectory.

    Attributes
    ----------
    distance_m : float
        Signed distance of the closest pair, m (negative: overlapping).
    frame : int
        Frame where it occurs.
    pair : tuple of str
        The two bodies (arm link, obstacle: a link, ``seat`` or ``wall``).
    per_frame_m : ndarray (K,)
        The smallest distance at every frame, m.
    """

    distance_m: float
    frame: int
    pair: tuple[str, str]
    per_frame_m: np.ndarray


@dataclass(frozen=True)
class Linearization:
    """Signed distances (n,) m of the checked pairs at one posture and their gradients
    (n, 29) m/rad in the joint angles (Pinocchio joint order)."""

    distance_m: np.ndarray
    gradient: np.ndarray
    pairs: tuple[int, ...]


class ClearanceModel:
    """Convex-hull collision model of the seated G1 in its scene (see module doc).

    Parameters
    ----------
    model : pinocchio.Model, optional
        G1 with a free-flyer root (``primitive_wbc.robot.load_pinocchio_model()`` if None).
    scene : SceneBoxes
        The seat and the wall.
    base : (7,) m and quaternion x, y, z, w
        Pelvis pose (the seated one by default).
    """

    def __init__(self, model=None, scene: SceneBoxes | None = None, base=None) -> None:
        import coal
        import pinocchio as pin

        from primitive_wbc.robot import load_pinocchio_model

        self._pin = pin
        files = g1_files()
        self.model = model if model is not None else load_pinocchio_model()
        self.data = self.model.createData()
        self.joint_names = joint_names(self.model)
        self.scene = scene or SceneBoxes()
        self.base = np.array(
            base if base is not None else (0.0, 0.0, 0.4708, 0.0, 0.0, 0.0, 1.0), float
        )
        dirs = [str(files.package_dir)]
        col = pin.buildGeomFromUrdf(self.model, str(files.urdf), pin.COLLISION, package_dirs=dirs)
        vis = pin.buildGeomFromUrdf(self.model, str(files.urdf), pin.VISUAL, package_dirs=dirs)
        gm = pin.GeometryModel()
        frame_of: dict[str, str] = {}
        wanted = set(BODY_LINKS) | {n for links in ARM_LINKS.values() for n in links}

        def add(go, name):
            g = go.geometry
            if isinstance(g, coal.BVHModelBase):
                g.buildConvexHull(True, "Qt")
                g = g.convex
            obj = pin.GeometryObject(name, go.parentJoint, go.parentFrame, go.placement, g)
            gm.addGeometryObject(obj)
            frame_of[name] = self.model.frames[go.parentFrame].name

        for go in col.geometryObjects:
            link = self.model.frames[go.parentFrame].name
            if link in wanted and not link.endswith("ankle_roll_link"):
                add(go, link)
        for go in vis.geometryObjects:  # the hands have only a visual mesh
            link = self.model.frames[go.parentFrame].name
            if link.endswith("rubber_hand") and link not in frame_of.values():
                add(go, link)
        for name, (x0, x1, y0, y1, z0, z1) in (
            ("seat", self.scene.seat),
            ("wall", self.scene.wall),
        ):
            box = coal.Box(x1 - x0, y1 - y0, z1 - z0)
            oMb = pin.SE3(np.eye(3), np.array([x0 + x1, y0 + y1, z0 + z1]) / 2)
            gm.addGeometryObject(pin.GeometryObject(name, 0, 0, oMb, box))
        self.names = tuple(o.name for o in gm.geometryObjects)
        missing = wanted - set(self.names)
        if missing:
            raise ValueError(f"G1's model lacks collision geometry for {sorted(missing)}")
        gid = {n: k for k, n in enumerate(self.names)}
        pairs = []
        for side, links in ARM_LINKS.items():
            other = ARM_LINKS["left" if side == "right" else "right"]
            for a in links:
                for b in (*BODY_LINKS, "seat", "wall"):
                    pairs.append((gid[a], gid[b]))
                if side == "right":  # each pair of arms once
                    pairs += [(gid[a], gid[b]) for b in other]
        for a, b in pairs:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        self.geom_model = gm
        self.geom_data = pin.GeometryData(gm)
        for req in self.geom_data.distanceRequests:
            req.enable_signed_distance = True
            # coal's default 1e-6 m leaves the witness points (the gradient) a few percent
            # off on flat faces of the hulls
            req.gjk_tolerance = GJK_TOLERANCE
            req.epa_tolerance = GJK_TOLERANCE
        # broad phase: a bounding sphere of every object in its joint's frame (the boxes:
        # their world extent)
        self._centers = []
        self._radii = np.zeros(len(self.names))
        for k, o in enumerate(gm.geometryObjects):
            o.geometry.computeLocalAABB()
            self._centers.append(np.asarray(o.geometry.aabb_center, float).copy())
            self._radii[k] = float(o.geometry.aabb_radius)
        self._boxes = {gid["seat"]: self.scene.seat, gid["wall"]: self.scene.wall}
        self.pairs = tuple((self.names[a], self.names[b]) for a, b in pairs)
        self._pair_index = np.array(pairs)
        self._lever = self._levers()
        self._joint_of = [int(o.parentJoint) for o in gm.geometryObjects]
        # the broad phase's spheres per pair: index of the world box (-1: a link) and the
        # sum of the radii (a box: the link's radius alone)
        boxes = list(self._boxes)
        self._box_of = np.array([boxes.index(b) if b in boxes else -1 for _, b in pairs])
        self._box_lo = np.array([np.asarray(self._boxes[k][0::2], float) for k in boxes])
        self._box_hi = np.array([np.asarray(self._boxes[k][1::2], float) for k in boxes])
        a, b = self._pair_index[:, 0], self._pair_index[:, 1]
        self._reach = self._radii[a] + np.where(self._box_of >= 0, 0.0, self._radii[b])
        self.touch_pairs = tuple(
            k for k, (a, b) in enumerate(self.pairs) if a in TOUCH_HAND_LINKS and b == "wall"
        )

    def _levers(self) -> np.ndarray:
        """(n_pairs, 29) m/rad: how far a pair's distance can change per rad of each joint,
        in any posture (:meth:`distances`' ``references``). A joint above both shapes of a
        pair moves them together (0); one above a single shape moves its points by at most
        |Δq| times their farthest reach from the joint's origin: the lengths of the links
        down to the shape's joint plus the reach of its bounding sphere there."""
        model, gm = self.model, self.geom_model
        reach = np.zeros((len(self.names), model.njoints))  # m, shape x joint above it
        for k, o in enumerate(gm.geometryObjects):
            chain = list(model.supports[o.parentJoint])
            tip = np.linalg.norm(o.placement.act(self._centers[k])) + self._radii[k]
            length = tip
            for j in reversed(chain):  # from the shape's joint up to the root
                reach[k, j] = length
                length += np.linalg.norm(model.jointPlacements[j].translation)
        col = {j: model.joints[j].idx_q - 7 for j in range(2, model.njoints)}
        lever = np.zeros((len(self.pairs), model.nq - 7))
        for row, (a, b) in enumerate(self._pair_index):
            ja, jb = (set(model.supports[gm.geometryObjects[int(i)].parentJoint]) for i in (a, b))
            for j in ja ^ jb:
                if j in col:  # revolute joints of the posture (not the fixed base)
                    lever[row, col[j]] = reach[a, j] + reach[b, j]
        return lever

    # ------------------------------------------------------------------ distances
    def _q(self, posture: np.ndarray) -> np.ndarray:
        posture = np.asarray(posture, float)
        if posture.shape != (self.model.nq - 7,):
            raise ValueError(f"posture must be ({self.model.nq - 7},) rad, got {posture.shape}")
        return np.concatenate([self.base, posture])

    def distances(
        self, posture: np.ndarray, cutoff: float | None = None, references=()
    ) -> np.ndarray:
        """Signed distance (n_pairs,) m of every pair (:attr:`pairs`) at a joint posture
        (29,) rad (Pinocchio joint order).

        With ``cutoff`` (m), pairs whose bounding spheres are farther apart than that get
        that lower bound of their distance instead (> cutoff; exact for the others): the
        broad phase of the clearance term, which needs only the pairs near the margin.
        ``references``, pairs (posture (29,) rad, its distances (n_pairs,) m: exact or lower
        bounds, as this returns them), tighten that broad phase: a pair's distance moves by at
        most ``lever @ |posture - reference|`` (:meth:`_levers`), so a pair that was far
        enough at a nearby posture (the same frame at the previous iteration, the previous
        frame) is not computed either.
        """
        pin = self._pin
        q = self._q(posture)
        if cutoff is None:
            pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q)
            return np.array([r.min_distance for r in self.geom_data.distanceResults])
        bound = np.full(len(self.pairs), -np.inf)
        for q_ref, d_ref in references:
            np.maximum(bound, d_ref - self._lever @ np.abs(q[7:] - q_ref), out=bound)
        check = np.flatnonzero(bound < cutoff)
        if not len(check):  # every pair far enough from its distance at a reference
            return bound
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data)
        oMg = self.geom_data.oMg
        centers = np.array([oMg[k].act(c) for k, c in enumerate(self._centers)])
        # bounding spheres: of two links, and of a link against a world box
        a, b = self._pair_index[check, 0], self._pair_index[check, 1]
        gap = centers[a] - centers[b]
        box = self._box_of[check]
        on = box >= 0
        if np.any(on):
            c = centers[a[on]]
            lo, hi = self._box_lo[box[on]], self._box_hi[box[on]]
            gap[on] = c - np.minimum(np.maximum(c, lo), hi)
        sphere = np.sqrt(np.einsum("ij,ij->i", gap, gap)) - self._reach[check]
        bound[check] = np.maximum(bound[check], sphere)
        results = self.geom_data.distanceResults
        gm, gd = self.geom_model, self.geom_data
        for k in check[bound[check] < cutoff].tolist():
            pin.computeDistance(gm, gd, k)
            bound[k] = results[k].min_distance
        return bound

    def linearize(self, posture: np.ndarray, below: float = np.inf) -> Linearization:
        """Distances of the pairs closer than ``below`` m and their gradients (m/rad) in the
        joint angles: ``n^T (J_2(p2) - J_1(p1))`` (see module doc)."""
        d = self.distances(posture, cutoff=below if np.isfinite(below) else None)
        close = np.flatnonzero(d < below)
        grad = self.gradients(posture, close)
        return Linearization(distance_m=d[close], gradient=grad, pairs=tuple(int(k) for k in close))

    def gradients(self, posture: np.ndarray, pairs) -> np.ndarray:
        """Gradients (len(pairs), 29) m/rad of the distances of ``pairs`` (indices into
        :attr:`pairs`) at the posture of the last :meth:`distances` call (its witness
        points and normals), which must have computed them exactly."""
        pin = self._pin
        grad = np.zeros((len(pairs), self.model.nv - 6))
        if not len(pairs):
            return grad
        pin.computeJointJacobians(self.model, self.data, self._q(posture))
        results = self.geom_data.distanceResults
        world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        jacobians: dict[int, np.ndarray] = {}
        rows, normals, arms, blocks = [], [], [], []
        for row, k in enumerate(pairs):
            res = results[int(k)]
            n = np.asarray(res.normal)  # from shape 1 to shape 2
            a, b = self._pair_index[k]
            for jid, p, sign in (
                (self._joint_of[a], res.getNearestPoint1(), -1.0),
                (self._joint_of[b], res.getNearestPoint2(), 1.0),
            ):
                if jid == 0:  # fixed in the world
                    continue
                if jid not in jacobians:
                    jacobians[jid] = pin.getJointJacobian(self.model, self.data, jid, world)
                rows.append(row)
                normals.append(sign * n)
                arms.append(np.asarray(p) - self.data.oMi[jid].translation)
                blocks.append(jacobians[jid])
        # n^T (J_v - [r]x J_w) = n^T J_v + (r x n)^T J_w, per shape
        n, r = np.array(normals), np.array(arms)
        weights = np.empty((len(n), 6))
        weights[:, :3] = n
        weights[:, 3] = r[:, 1] * n[:, 2] - r[:, 2] * n[:, 1]  # r x n
        weights[:, 4] = r[:, 2] * n[:, 0] - r[:, 0] * n[:, 2]
        weights[:, 5] = r[:, 0] * n[:, 1] - r[:, 1] * n[:, 0]
        contrib = np.einsum("ij,ijk->ik", weights, np.array(blocks))
        np.add.at(grad, np.array(rows), contrib[:, 6:])
        return grad

    def clearance(self, postures: np.ndarray, skip_touch_from: int | None = None) -> Clearance:
        """The smallest clearance over postures (K, 29) rad; from frame ``skip_touch_from`` on
        (the guarded approach) the touching hand's pairs with the wall are left out."""
        postures = np.atleast_2d(np.asarray(postures, float))
        best = (np.inf, -1, -1)
        per_frame = np.full(len(postures), np.inf)
        for t, posture in enumerate(postures):
            d = self.distances(posture)
            if skip_touch_from is not None and t >= skip_touch_from:
                d[list(self.touch_pairs)] = np.inf
            k = int(np.argmin(d))
            per_frame[t] = d[k]
            if d[k] < best[0]:
                best = (float(d[k]), t, k)
        return Clearance(
            distance_m=best[0],
            frame=best[1],
            pair=self.pairs[best[2]] if best[2] >= 0 else ("", ""),
            per_frame_m=per_frame,
        )


class ClearanceTerm:
    """The clearance term of Psi for one trajectory in a primitive's joint space (Eq. 27,
    beyond the paper): ``-(w_c / 2) sum_{t, pairs} max(0, r_t - d_t(x_t))^2``.

    ``d_t`` is the signed distance of a pair at frame t (:class:`ClearanceModel`), ``r_t``
    its required clearance: ``margin``, except for a pair closer than the margin at the
    first frame (a rest contact, e.g. hands resting on the thighs), whose requirement is the
    largest distance it has had so far (capped at the margin): it may leave the contact,
    never press deeper nor come back. :meth:`quadratic` linearizes ``d_t`` at the current
    trajectory (``d_t(x) ~ d_t + g_t^T (x - x_t)``, like the touch goal's IK), which gives
    the Eq. 27 system a rank-one block ``w_c g g^T`` per active pair and frame.

    Parameters
    ----------
    model : ClearanceModel
    joint_names : sequence of str
        The trajectory's joints (its column order); G1's others at ``held`` (29,) rad.
    margin : float
        m.
    weight : float
        w_c, m^-2.
    joints : sequence of str
        The joints the term may move (its gradient is zero on the others).
    skip_touch_from : int, optional
        From this frame on the touching hand's pairs with the wall are left out.
    from_rest : bool
        The first frame is a rest posture: its contacts may be left, not deepened (see
        above); False: the margin everywhere.
    push_out : bool
        The Gauss-Newton model's target for a pair in it (within :data:`MODEL_BUFFER` of its
        requirement): True, requirement + MODEL_BUFFER (an M-step of the synthesis clears
        it at once); False, the requirement for a pair short of it and its present distance
        for one that keeps it (:func:`keep_clear`'s corrections: pushing every nearby pair
        out by up to 5 mm in the first free frame after pinned ones moved the left shoulder
        roll of a corrected transfer at 7.3 rad/s, and ratcheted the rest contacts out,
        whose requirement is their own largest distance so far).
    bounds : (lower, upper), optional
        Joint limits (d,) rad in the trajectory's column order: :func:`keep_clear` and
        :func:`project` keep their iterates within them (or within where a joint already
        was, if it started beyond), and :meth:`quadratic` adds ``(LIMIT_WEIGHT / 2) sum
        (q - limit)^2`` over the joints beyond them, linearized alike (exactly: it is
        quadratic), so that the synthesis's halved M-steps do not trade a limit for
        clearance. Without them the free arm's rest posture moved out of the seat pocket
        put the left wrist pitch 0.39 rad past its limit, and a synthesis of a 1.1 s motion
        with a free last frame the left wrist roll 3.8 rad past its own.
    """

    def __init__(
        self,
        model: ClearanceModel,
        joint_names,
        held: np.ndarray,
        margin: float,
        weight: float,
        joints,
        skip_touch_from: int | None = None,
        from_rest: bool = False,
        push_out: bool = True,
        bounds=None,
    ) -> None:
        self.model = model
        self.bounds = None if bounds is None else tuple(np.asarray(b, float) for b in bounds)
        self.from_rest = bool(from_rest)
        self.push_out = bool(push_out)
        self.order = np.array([model.joint_names.index(n) for n in joint_names])
        self.held = np.asarray(held, float)
        self.margin = float(margin)
        self.weight = float(weight)
        self.free = np.array([n in set(joints) for n in joint_names])
        self.skip_touch_from = skip_touch_from
        if self.bounds is not None and any(b.shape != (len(self.order),) for b in self.bounds):
            raise ValueError(f"bounds must be two ({len(self.order)},) arrays of rad")
        #: per frame of the last :meth:`quadratic` (posture, distances): the references of
        #: the next one's broad phase
        self._last: list = []

    def _distances(self, z: np.ndarray, beyond: float) -> np.ndarray:
        """Distances (K, n_pairs) m along z, exact up to ``beyond`` m past the margin."""
        cut = self.margin + beyond
        return np.array([self.model.distances(self.posture(f), cutoff=cut) for f in z])

    def posture(self, frame: np.ndarray) -> np.ndarray:
        """G1's joint posture (29,) rad of one frame."""
        q = self.held.copy()
        q[self.order] = frame
        return q

    def _required(self, D: np.ndarray, from_rest: bool | None = None) -> np.ndarray:
        """r (K, n_pairs), m, from the distances D (K, n_pairs) along the trajectory."""
        r = np.full(D.shape, self.margin)
        if self.from_rest if from_rest is None else from_rest:
            run = np.maximum.accumulate(D, axis=0)
            r = np.where(D[0] < self.margin, np.minimum(run, self.margin), self.margin)
        if self.skip_touch_from is not None:
            r[self.skip_touch_from :, list(self.model.touch_pairs)] = -np.inf
        return r

    def penalty(self, z: np.ndarray) -> float:
        """``(w_c / 2) sum max(0, r - d)^2`` of a trajectory z (K, d) rad."""
        D = self._distances(z, BROAD_PHASE)
        short = np.maximum(self._required(D) - D, 0.0)
        return 0.5 * self.weight * float(np.sum(short * short))

    def quadratic(self, z: np.ndarray, from_rest: bool | None = None):
        """Penalty at z (K, d) and its Gauss-Newton model: blocks H (K, d, d) m^-2 rad^-2
        and b (K, d) such that the linearized penalty is ``(1/2) x^T H x - b^T x + c``
        (with ``bounds``, the joint-limit penalty included)."""
        K, d = z.shape
        rest = self.from_rest if from_rest is None else from_rest
        touch = list(self.model.touch_pairs)
        H = np.zeros((K, d, d))
        b = np.zeros((K, d))
        total = 0.0
        first = run = None
        last = self._last if len(self._last) == K else [None] * K
        prev = None
        for t in range(K):
            posture = self.posture(z[t])
            refs = [r for r in (last[t], prev) if r is not None]
            D = self.model.distances(posture, cutoff=self.margin + BROAD_PHASE, references=refs)
            last[t] = prev = (posture, D)
            # the requirement of _required, frame by frame (running max of rest contacts)
            if first is None:
                first, run = D < self.margin, D.copy()
            else:
                np.maximum(run, D, out=run)
            r = np.where(first, np.minimum(run, self.margin), self.margin) if rest else None
            if r is None:
                r = np.full(D.shape, self.margin)
            if self.skip_touch_from is not None and t >= self.skip_touch_from:
                r[touch] = -np.inf
            short = np.maximum(r - D, 0.0)
            total += float(np.sum(short * short))
            # the model also holds the pairs within MODEL_BUFFER of their requirement: a step
            # that would bring them in is seen before
            active = np.flatnonzero(r + MODEL_BUFFER - D > 0.0)
            if not len(active):
                continue
            G = self.model.gradients(posture, active)[:, self.order] * self.free  # m/rad
            if self.push_out:  # out at requirement + MODEL_BUFFER
                c = r[active] + MODEL_BUFFER - D[active]
            else:  # at the requirement if short of it, else where it is
                c = np.maximum(r[active] - D[active], 0.0)
            c = c + G @ z[t]  # target of g^T x, m
            H[t] = self.weight * G.T @ G
            b[t] = self.weight * G.T @ c
        self._last = last
        penalty = 0.5 * self.weight * total
        if self.bounds is not None:
            lower, upper = self.bounds
            limit = np.clip(z, lower, upper)  # the nearest posture within the limits
            t_on, j_on = np.nonzero(limit != z)
            if len(t_on):
                H[t_on, j_on, j_on] += LIMIT_WEIGHT
                b[t_on, j_on] += LIMIT_WEIGHT * limit[t_on, j_on]
                penalty += 0.5 * LIMIT_WEIGHT * float(np.sum((z - limit) ** 2))
        return penalty, H, b

    def clearance(self, z: np.ndarray) -> Clearance:
        """:meth:`ClearanceModel.clearance` of z (K, d) with this term's requirements:
        the distance reported is ``d - r + margin`` (equal to d wherever r = margin)."""
        D = self._distances(z, 0.05)
        E = D - self._required(D) + self.margin
        t, k = np.unravel_index(int(np.argmin(E)), E.shape)
        return Clearance(float(E[t, k]), int(t), self.model.pairs[k], E.min(axis=1))


def keep_clear(
    z: np.ndarray,
    term: ClearanceTerm,
    w_d: float,
    pinned=(),
    pin_weight: float = 1e12,
    w_dev: float = 1e4,
    iterations: int = 30,
    tol: float = 1e-4,
    max_step: float = 0.1,
) -> np.ndarray:
    """A trajectory (K, d) rad near z that keeps clear (Gauss-Newton on
    ``(w_d / 2) |D (x - z)|^2 + (w_dev / 2) |x - z|^2 + pins + clearance term``: the jerk
    of the correction, D the third differences per frame, rad^-2, and its size, rad^-2 (the
    directions the distances do not see stay put); ``pinned`` frames held at z with
    ``pin_weight``).
    Used for the transfer and the guarded approach, which are not synthesized from the
    primitive. At most ``max_step`` rad per iteration; stops when no pair falls short by
    more than :data:`CONVERGED_SHORTFALL` or a step is below ``tol`` rad, and returns the
    iterate of least penalty."""
    from motion_primitive_pkg.synthesis import apply_jerk, solve_banded

    z0 = np.asarray(z, float)
    x = z0.copy()
    K, d = x.shape
    if K < 4:
        return x
    pins = np.full(K, float(w_dev))
    pins[list(pinned)] = pin_weight
    idx = np.arange(d)
    rhs = pins[:, None] * z0 + w_d * apply_jerk(z0)

    def solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
        H[:, idx, idx] += pins[:, None]
        return solve_banded(H, b + rhs, w_d)

    done = 0.5 * term.weight * CONVERGED_SHORTFALL**2
    return _least_penalty_descent(
        x, term.quadratic, solve, iterations, tol, max_step, done, _bounds(term, z0)
    )


def _bounds(term: ClearanceTerm, start: np.ndarray):
    """The box the iterates of :func:`keep_clear` / :func:`project` stay in: the term's
    joint limits, widened to ``start`` where it lies beyond them (None: no limits)."""
    if term.bounds is None:
        return None
    lower, upper = term.bounds
    return np.minimum(lower, start), np.maximum(upper, start)


def project(
    frame: np.ndarray,
    term: ClearanceTerm,
    iterations: int = 60,
    tol: float = 1e-4,
    max_step: float = 0.1,
):
    """The posture (d,) rad nearest ``frame`` (unit weight per rad^2) that keeps clear:
    Gauss-Newton on ``|x - frame|^2 / 2 + penalty`` (one frame of :class:`ClearanceTerm`,
    requirement the margin; at most ``max_step`` rad per iteration). For the pinned first
    and last frames of a motion."""
    x0 = np.asarray(frame, float)

    def quadratic(x: np.ndarray):
        penalty, H, b = term.quadratic(x[None], from_rest=False)
        return penalty, H[0], b[0]

    def solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.linalg.solve(np.eye(len(x0)) + H, x0 + b)

    done = 0.5 * term.weight * CONVERGED_SHORTFALL**2
    return _least_penalty_descent(
        x0.copy(), quadratic, solve, iterations, tol, max_step, done, _bounds(term, x0)
    )


def _least_penalty_descent(
    x,
    quadratic,
    solve,
    iterations: int,
    tol: float,
    max_step: float,
    done: float = 0.0,
    bounds=None,
):
    """Gauss-Newton of :func:`keep_clear` and :func:`project`: ``quadratic(x)`` -> (penalty,
    H, b) of the clearance term at x, ``solve(H, b)`` -> the next iterate; at most
    ``max_step`` rad per iteration (the linearization holds only nearby); stops when the
    penalty is at most ``done`` (:data:`CONVERGED_SHORTFALL` of the callers: no pair falls
    shorter than that) or a step is below ``tol`` rad; returns the iterate of least penalty.
    With ``bounds`` (lower, upper) every iterate is clipped into them (projected
    Gauss-Newton)."""
    best = (np.inf, x)
    for _ in range(iterations):
        penalty, H, b = quadratic(x)
        if penalty < best[0]:
            best = (penalty, x)
        if penalty <= done or not np.any(H):
            break
        x_new = solve(H, b)
        step = float(np.max(np.abs(x_new - x)))
        if step > max_step:
            x_new = x + (x_new - x) * (max_step / step)
        if bounds is not None:
            x_new = np.clip(x_new, *bounds)
        x = x_new
        if step < tol:
            break
    return best[1]


@dataclass(frozen=True)
class ClearanceConfig:
    """Clearance of the synthesized motion (the values and their defaults: ``clearance.*``
    of :data:`motion_primitive_pkg.server_config.SCHEMA`)."""

    enabled: bool = True
    margin: float = 0.02  # m
    weight: float = 1.0e9  # w_c, m^-2
    tolerance: float = 0.005  # m a checked plan may fall short of the margin
    touch_frames: int = 25  # last frames of a guarded touch's motion without hand-wall pairs
    scene: SceneBoxes = SceneBoxes()

    def __post_init__(self) -> None:
        if not (self.margin >= 0.0 and self.weight > 0.0 and self.tolerance >= 0.0):
            raise ValueError(f"clearance needs margin >= 0 m, weight > 0, tolerance >= 0: {self}")
