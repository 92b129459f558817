"""Differential inverse kinematics for the legs: damped least squares on the position-only Jacobian.

A spider walks on the tips of its legs, so only the foot position matters (the "half Jacobian" the paper
planned, 3 x (B + 2) per leg: 3 x 7 for a spider's five bones). All legs (of all spiders) are solved
together as one batch of N legs.
Hard joint limits clamp the angles; comfort springs, projected into the Jacobian's null space, pull
joints back into their comfortable range without moving the foot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import einsum, flatnonzero


@dataclass(frozen=True)
class IKSettings:
    """Tunables of the solver.

    damping_share : DLS damping lambda as a share of the mean leg length (metres / metres).
    comfort_gain : strength of the comfort springs, 1 / iteration.
    max_step_rad : largest change of any joint in one iteration, radians.
    tolerance_share : residual (share of the leg length) under which a leg counts as solved.
    stall_ratio : a leg whose residual fell by less than this factor in an iteration stops (it is stuck
        against a limit or out of reach; more iterations would not move it).
    restart_share / restart_iterations : a leg left farther than this share of its length from its target
        is solved again from the comfortable pose, with at least this many iterations.
    """

    damping_share: float = 0.03
    comfort_gain: float = 0.25
    max_step_rad: float = 0.35
    tolerance_share: float = 2e-4
    stall_ratio: float = 0.98
    restart_share: float = 0.03
    restart_iterations: int = 10


def _fill_jacobian(J: np.ndarray, axes: np.ndarray, ey: np.ndarray, ez: np.ndarray, rel: np.ndarray,
                   to_tip: np.ndarray) -> None:
    """The foot's position Jacobian (N, 3, B + 2) into ``J``: each hip axis (``axes`` (N, 3, 3), columns yaw
    about the mount's Z, pitch, roll) crossed with the foot ``rel`` (N, 3); each hinge's column from the
    leg plane's axes ``ey``, ``ez`` (N, 3) and ``to_tip`` (N, 2, B - 1), the (y, z) offsets in that plane
    from each hinge to the tip."""
    # Row i of the cross products: axes' row i+1 times rel[i+2] minus axes' row i+2 times rel[i+1].
    # (take: cheaper than fancy indexing on these small arrays; the same values.)
    J[:, :, 0:3] = axes.take(_NEXT, axis=1) * rel.take(_AFTER, axis=1)[:, :, None] \
        - axes.take(_AFTER, axis=1) * rel.take(_NEXT, axis=1)[:, :, None]
    J[:, :, 3:] = ez[:, :, None] * to_tip[:, None, 0] - ey[:, :, None] * to_tip[:, None, 1]


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # the cyclic successors of components 0, 1, 2


def _priority_step(J: np.ndarray, lam2: np.ndarray, foot_err: np.ndarray, joint_err: np.ndarray) -> np.ndarray:
    """(N, B + 2) joint step of a two-task damped least squares with priorities: the foot first (rows 0..2
    of ``J`` (N, 6, B + 2), error ``foot_err`` (N, 3)), the joint only through the foot task's null space
    (rows 3..5, ``joint_err`` (N, 3)); ``lam2`` (N, 6, 6) the squared damping."""
    J1, J2 = J[:, :3], J[:, 3:]
    J1t = J1.transpose(0, 2, 1)
    # (Both systems are damped 3 x 3 and symmetric positive definite: solved by their adjugates, not LAPACK,
    # whose per-call cost on small batches was most of a crowd's null-space moves.)
    adjugate, det = _adjugate_sym3(J1 @ J1t + lam2[:, :3, :3])
    pinv1 = J1t @ (adjugate / det[:, None, None])  # (N, B + 2, 3)
    step1 = einsum("nij,nj->ni", pinv1, foot_err)
    null = _eye(J.shape[2]) - pinv1 @ J1
    J2n = J2 @ null
    J2nt = J2n.transpose(0, 2, 1)
    rest = joint_err - einsum("nij,nj->ni", J2, step1)
    gram = J2n @ J2nt + lam2[:, 3:, 3:]
    step2 = einsum("nij,nj->ni", J2nt, _solve_sym3(gram, rest))
    return step1 + einsum("nij,nj->ni", null, step2)


_EYES: dict[int, np.ndarray] = {}


def _eye(size: int) -> np.ndarray:
    """The (size, size) identity, made once per size (read only)."""
    eye = _EYES.get(size)
    if eye is None:
        eye = _EYES[size] = np.eye(size)
        eye.flags.writeable = False
    return eye


# Cofactors of a 3x3 matrix flattened row-major (a0..a8): entries 00 01 02 11 12 22 of its adjugate, each
# a[P] * a[Q] - a[R] * a[T]; for a symmetric matrix these six fill the whole (symmetric) adjugate.
# The four factors P, Q, R, T of the six cofactors, gathered by one index (rows of 6) in the order P, R, Q, T:
# the two products P * Q and R * T are then one multiply of the gather's halves.
_COF_PQRT = np.array([4, 2, 1, 0, 2, 0, 5, 1, 2, 2, 0, 1, 8, 7, 5, 8, 3, 4, 7, 8, 4, 6, 5, 3])
_SYM = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])  # the six unique entries back to a full 3x3, row-major


def _adjugate_sym3(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The adjugates (N, 3, 3) and determinants (N,) of symmetric (N, 3, 3) matrices ``A`` (the inverse is
    their ratio)."""
    a = A.reshape(-1, 9)
    f = a[:, _COF_PQRT].reshape(-1, 2, 12)
    pq_rt = f[:, 0] * f[:, 1]  # (N, 12): P * Q, then R * T
    cof = pq_rt[:, :6] - pq_rt[:, 6:]  # (N, 6)
    return cof[:, _SYM].reshape(-1, 3, 3), einsum("ni,ni->n", a[:, :3], cof[:, :3])


def _solve_sym3(A: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Solve the symmetric positive definite (N, 3, 3) systems ``A x = r`` for (N, 3) ``r`` by the adjugate.

    A is damped, so never singular; a few whole-array operations, several times faster than
    np.linalg.solve on many tiny systems.
    """
    adjugate, det = _adjugate_sym3(A)
    return einsum("nij,nj->ni", adjugate, r) / det[:, None]


class _LegPlanes:
    """The cosines and sines a leg chain needs, and the leg planes' axes from them, for N legs of B bones.

    ``cs`` (N, 2, B + 3): cosines (row 0) and sines (row 1) of the three hip angles, then of the leg plane's
    cumulative hinge angles (0 for the coxa, which lies along the plane's Y); filled by :meth:`at`.
    ``mounts`` (N, 3, 3): the legs' base frames.
    """

    def __init__(self, mounts: np.ndarray, bones: int):
        n = mounts.shape[0]
        self.mx, self.my, self.mz = mounts[:, :, 0], mounts[:, :, 1], mounts[:, :, 2]
        self.ang = np.zeros((n, bones + 3))
        self.cs = np.empty((n, 2, bones + 3))
        cos, sin = self.cs[:, 0], self.cs[:, 1]
        self.cos, self.sin = cos, sin
        # (N, 1) views of the hip angles' cosines and sines (filled in place by at)
        self.hip = cos[:, 0:1], sin[:, 0:1], cos[:, 1:2], sin[:, 1:2], cos[:, 2:3], sin[:, 2:3]

    def at(self, theta: np.ndarray) -> tuple:
        """Fill ``cs`` for angles ``theta`` (N, B + 2) radians; returns the pitch axis, ey and ez (N, 3) each,
        body frame: columns of mount @ Rz(yaw) @ Rx(pitch) @ Ry(roll), in closed form (see
        skeleton.hip_rotation); ey, ez span the leg's plane."""
        ang = self.ang
        ang[:, :3] = theta[:, :3]
        np.add.accumulate(theta[:, 3:], axis=1, out=ang[:, 4:])  # = np.cumsum, without its wrapper
        np.cos(ang, out=self.cos)
        np.sin(ang, out=self.sin)
        ca, sa, cb, sb, cc, sc = self.hip
        mx, my, mz = self.mx, self.my, self.mz
        pitch_axis = mx * ca + my * sa
        d = my * ca - mx * sa
        ey = d * cb + mz * sb
        # (mz cb - d sb is the same number as (-d) sb + mz cb: IEEE negation and sums are exact that way)
        ez = pitch_axis * sc + (mz * cb - d * sb) * cc
        return pitch_axis, ey, ez


def _hip_columns(axes: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Each hip axis crossed with each task's point, (T, N, axis, component): ``axes`` (N, 3, 3) rows the
    three hip axes, ``rel`` (T, N, 3) the points from the hip (component i is the axis' component i+1 times
    the point's i+2 minus its i+2 times the point's i+1)."""
    return axes.take(_NEXT, axis=2) * rel.take(_AFTER, axis=2)[:, :, None] \
        - axes.take(_AFTER, axis=2) * rel.take(_NEXT, axis=2)[:, :, None]


class IKSolver:
    """Solver for a batch of N legs with fixed hips (body frame of each spider).

    Parameters
    ----------
    hips : (N, 3) hip positions, metres.  mounts : (N, 3, 3) leg base frames.  lengths : (N, B) metres
    (B bones a leg).  joint_min, joint_max, comfort_min, comfort_max : (N, B + 2) radians.
    """

    #: Every per-leg array of a solver (leading axis N): what :meth:`subset` takes for the legs it keeps.
    PER_LEG = ("hips", "mounts", "lengths", "joint_min", "joint_max", "comfort_min", "comfort_max", "reach",
               "_lambda2", "_lam2_3", "_lengths_yz", "_tol", "_restart_at")

    def __init__(self, skeleton=None, *, hips=None, mounts=None, lengths=None, joint_min=None, joint_max=None,
                 comfort_min=None, comfort_max=None, settings: IKSettings | None = None):
        if skeleton is not None:
            hips, mounts, lengths = skeleton.hips, skeleton.mounts, skeleton.lengths
            joint_min, joint_max = skeleton.joint_min, skeleton.joint_max
            comfort_min, comfort_max = skeleton.comfort_min, skeleton.comfort_max
        self.hips = np.asarray(hips, float)
        self.mounts = np.asarray(mounts, float)
        self.lengths = np.asarray(lengths, float)
        self.joint_min = np.asarray(joint_min, float)
        self.joint_max = np.asarray(joint_max, float)
        self.comfort_min = np.asarray(comfort_min, float)
        self.comfort_max = np.asarray(comfort_max, float)
        self.settings = settings or IKSettings()
        n = self.hips.shape[0]
        for name in ("mounts", "lengths", "joint_min", "joint_max", "comfort_min", "comfort_max"):
            if getattr(self, name).shape[0] != n:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {n} legs like hips")
        leg = self.lengths.sum(axis=1)
        self.reach = leg  # (N,) metres: the leg stretched straight
        self._lambda2 = (self.settings.damping_share * leg) ** 2
        self._lam2_3 = self._lambda2[:, None, None] * np.eye(3)  # (N, 3, 3) the squared damping
        self._lengths_yz = self.lengths[:, None, :]  # (N, 1, B) for the chain's y and z at once
        self._tol = self.settings.tolerance_share * leg
        self._restart_at = self.settings.restart_share * self.lengths.sum(axis=1)  # (N,) metres

    @classmethod
    def concat(cls, solvers: list[IKSolver]) -> IKSolver:
        """One solver for the legs of several spiders, stacked in the given order."""
        def cat(name):
            return np.concatenate([getattr(s, name) for s in solvers])
        return cls(hips=cat("hips"), mounts=cat("mounts"), lengths=cat("lengths"), joint_min=cat("joint_min"),
                   joint_max=cat("joint_max"), comfort_min=cat("comfort_min"), comfort_max=cat("comfort_max"),
                   settings=solvers[0].settings)

    def joints(self, rows: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(K, B + 1, 3) hip, inner joints and foot of legs ``rows`` (K,) at ``angles`` (K, B + 2), body frame.

        The same as ``skeleton.leg_fk`` in closed form (cheaper: it runs at edges every step).
        """
        m = self.mounts[rows]
        mx, my, mz = m[:, :, 0], m[:, :, 1], m[:, :, 2]
        c, s = np.cos(angles[:, :3]), np.sin(angles[:, :3])
        ca, sa, cb, sb, cc, sc = c[:, 0:1], s[:, 0:1], c[:, 1:2], s[:, 1:2], c[:, 2:3], s[:, 2:3]
        ey = (my * ca - mx * sa) * cb + mz * sb
        ez = (mx * ca + my * sa) * sc + ((mx * sa - my * ca) * sb + mz * cb) * cc
        lengths = self.lengths[rows]
        cum = np.zeros((len(rows), lengths.shape[1]))
        cum[:, 1:] = np.cumsum(angles[:, 3:], axis=1)
        out = np.empty((len(rows), lengths.shape[1] + 1, 3))
        out[:, 0] = self.hips[rows]
        along = np.cumsum(lengths * np.cos(cum), axis=1)[:, :, None]
        up = np.cumsum(lengths * np.sin(cum), axis=1)[:, :, None]
        out[:, 1:] = self.hips[rows][:, None, :] + along * ey[:, None, :] + up * ez[:, None, :]
        return out

    def solve(self, angles: np.ndarray, targets: np.ndarray, iterations: int = 8, restart: bool = True,
              joints_out: np.ndarray | None = None):
        """Move the feet toward ``targets``.

        Parameters
        ----------
        angles : (N, B + 2) starting joint angles, radians (warm start: last frame's solution).
        targets : (N, 3) foot targets in each leg's body frame, metres.
        iterations : most iterations; stops early once every leg is within tolerance.
        joints_out : when given, an (N, B + 1, 3) array filled with the chain at the returned angles (hip,
            inner joints, foot; body frame, metres): the same numbers as :meth:`joints`, from the chain the
            last iteration computed anyway.

        Returns
        -------
        angles : (N, B + 2) radians, inside the hard limits.
        residual : (N,) distance from foot to target after solving, metres.

        A leg left far from its target (stuck against its limits in a folded pose) is solved again from
        the comfortable pose, and the better of the two solutions is kept (``restart``).
        """
        # (Clipping as minimum(maximum()): the same numbers as np.clip, without its Python wrappers; this
        # loop runs a few times a leg every frame, so numpy's per-call cost is most of its time.)
        jmin, jmax = self.joint_min, self.joint_max
        theta = np.minimum(np.maximum(np.asarray(angles, float), jmin), jmax)
        targets = np.asarray(targets, float)
        if theta.shape != jmin.shape or targets.shape != self.hips.shape:
            raise ValueError(f"angles {theta.shape} / targets {targets.shape} do not match {self.hips.shape[0]} legs")
        n = theta.shape[0]
        gain = self.settings.comfort_gain
        max_step = self.settings.max_step_rad
        stall = self.settings.stall_ratio
        cmin, cmax, tol = self.comfort_min, self.comfort_max, self._tol
        lam2 = self._lam2_3
        lengths = self._lengths_yz
        goal = targets - self.hips
        bones = self.lengths.shape[1]
        J = np.empty((n, 3, bones + 2))
        planes = _LegPlanes(self.mounts, bones)
        cs = planes.cs
        axes = np.empty((n, 3, 3))  # columns: the three hip axes in the body frame
        axes[:, :, 0] = planes.mz
        active = np.ones(n, dtype=bool)
        residual = None
        for it in range(iterations + 1):
            pitch_axis, ey, ez = planes.at(theta)
            chain = np.add.accumulate(lengths * cs[:, :, 3:], axis=2)  # (N, 2, B): joints 1..B, leg plane y, z
            tip = chain[:, :, -1:]
            rel = tip[:, 0] * ey + tip[:, 1] * ez
            err = goal - rel
            previous, residual = residual, np.sqrt(einsum("ij,ij->i", err, err))
            # Converged legs stay put, and so do legs that stopped improving (stuck against a limit or out
            # of reach): a leg's result never depends on its batch.
            active &= residual >= tol
            if previous is not None:
                active &= residual < stall * previous
            if it == iterations or not np.count_nonzero(active):
                if joints_out is not None:
                    joints_out[:, 0] = self.hips
                    joints_out[:, 1:] = self.hips[:, None, :] + chain[:, 0, :, None] * ey[:, None, :] \
                        + chain[:, 1, :, None] * ez[:, None, :]
                break
            axes[:, :, 1], axes[:, :, 2] = pitch_axis, ey  # (N, component, axis)
            _fill_jacobian(J, axes, ey, ez, rel, tip - chain[:, :, :-1])
            # Damped least squares toward the target, with the comfort spring in the task's null space:
            # step = J^T (J J^T + l^2)^-1 (err - J spring) + spring. (A contiguous J^T: numpy's batched
            # matmul is three times slower on a transposed view.)
            spring = gain * (np.minimum(np.maximum(theta, cmin), cmax) - theta)
            x = _solve_sym3(J @ np.ascontiguousarray(J.transpose(0, 2, 1)) + lam2,
                            err - einsum("nij,nj->ni", J, spring))
            step = einsum("nji,nj->ni", J, x) + spring
            # No joint moves more than max_step in one iteration; converged and stalled legs not at all.
            biggest = np.maximum(np.maximum.reduce(np.abs(step), axis=1), max_step)
            step *= (active * (max_step / biggest))[:, None]
            theta = np.minimum(np.maximum(theta + step, jmin), jmax)
        if restart:
            self._restart_stuck(theta, residual, targets, iterations, joints_out)
        return theta, residual

    def _restart_stuck(self, theta: np.ndarray, residual: np.ndarray, targets: np.ndarray, iterations: int,
                       joints_out: np.ndarray | None = None) -> None:
        """Legs left far from their targets, solved again from the comfortable pose; the better of the two
        solutions is kept (``theta`` (N, B + 2), ``residual`` (N,) and, when given, the chain ``joints_out``
        (N, B + 1, 3) updated in place)."""
        stuck = residual > self._restart_at
        if not np.count_nonzero(stuck):
            return
        sub = self.subset(stuck)
        comfort = 0.5 * (sub.comfort_min + sub.comfort_max)
        runs = max(iterations, self.settings.restart_iterations)
        chain = None if joints_out is None else np.empty((len(sub.hips),) + joints_out.shape[1:])
        again, again_res = sub.solve(comfort, targets[stuck], iterations=runs, restart=False, joints_out=chain)
        better = again_res < residual[stuck] - 1e-9
        idx = flatnonzero(stuck)[better]
        theta[idx] = again[better]
        residual[idx] = again_res[better]
        if joints_out is not None:
            joints_out[idx] = chain[better]

    def clear_joint(self, angles: np.ndarray, foot_targets: np.ndarray, joint: np.ndarray,
                    joint_targets: np.ndarray, iterations: int = 6, weight: float = 0.7,
                    joints_out: np.ndarray | None = None):
        """Move one inner joint per leg toward a target while keeping the foot on its target.

        Used to lift a knee out of the surface at an edge without moving a planted foot: damped least
        squares with task priority, the foot task first and the joint task (scaled by ``weight``) in its
        null space.

        Parameters
        ----------
        angles : (N, B + 2) radians.  foot_targets : (N, 3) metres, body frame.
        joint : (N,) int, which chain point to move: 1 (the coxa's tip: the hip angles alone move it), 2 (knee:
            femur tip), 3 or 4 (the joints below it).
        joint_targets : (N, 3) where that joint should go, metres, body frame.
        joints_out : when given, (N, B + 1, 3) filled with the chain at the returned angles (as :meth:`solve`).

        Returns
        -------
        angles : (N, B + 2) inside the hard limits.  residual : (N,) foot distance to its target, metres.
        """
        jmin, jmax = self.joint_min, self.joint_max
        theta = np.minimum(np.maximum(np.array(angles, float), jmin), jmax)  # (np.clip's numbers)
        n = theta.shape[0]
        lam2 = self._lambda2[:, None, None] * _eye(6)
        bones = self.lengths.shape[1]
        J = np.zeros((n, 6, bones + 2))
        # The two tasks side by side (task-major: the foot, then the joint), each task's rows scaled by its
        # weight: where each wants its point (from the hip), and the hinges that move that point (those
        # distal to the moved joint do not).
        w = np.array([1.0, weight])[:, None, None]  # (2, 1, 1)
        goal = np.stack([foot_targets - self.hips, joint_targets - self.hips])  # (2, N, 3)
        point = np.stack([np.full(n, bones - 1), joint - 1])  # (2, N) chain point (1..B) as an index of 0..B-1
        fixed = np.arange(bones - 1)[None, None, :] >= point[:, :, None]  # (2, N, B - 1)
        # (2, N, 2) each task's point's y and z in the (N, 2, B) chain below, flattened
        at = (np.arange(n) * (2 * bones))[None, :, None] + np.array([0, bones]) + point[:, :, None]
        fixed = fixed[:, :, None, :]  # (2, N, 1, B - 1): for y and z alike
        # J's rows as (N, task, component, column), for the blocks to be written into in place
        tasks = J.reshape(n, 2, 3, bones + 2)
        # (one cosine and one sine call for the hip and hinge angles, into one array, so the chain's y and z
        # come in one go)
        planes = _LegPlanes(self.mounts, bones)
        cs = planes.cs
        axes = np.empty((n, 3, 3))  # rows: the three hip axes (yaw about the mount's Z, pitch, roll), body frame
        axes[:, 0] = planes.mz
        for _ in range(iterations):
            pitch_axis, ey, ez = planes.at(theta)
            chain = np.add.accumulate(self._lengths_yz * cs[:, :, 3:], axis=2)  # (N, 2, B) points 1..B, plane y, z
            tyz = chain.take(at)  # (2, N, 2) each task's point
            ty, tz = tyz[:, :, 0:1], tyz[:, :, 1:2]
            rel = ty * ey + tz * ez  # (2, N, 3)
            # Hip columns: each hip axis (yaw, pitch, roll) crossed with the point, (2, N, axis, component)
            axes[:, 1], axes[:, 2] = pitch_axis, ey
            tasks[:, :, :, 0:3] = _hip_columns(axes, rel).transpose(1, 0, 3, 2)
            dyz = np.where(fixed, 0.0, tyz[:, :, :, None] - chain[:, :, :-1])  # (2, N, 2, B - 1)
            dy, dz = dyz[:, :, 0], dyz[:, :, 1]
            hinge = ez[:, :, None] * dy[:, :, None, :] - ey[:, :, None] * dz[:, :, None, :]  # (2, N, 3, B - 1)
            tasks[:, :, :, 3:] = hinge.transpose(1, 0, 2, 3)
            # Each task's rows scaled by its weight, both blocks at once (the foot's weight is 1: x * 1.0 is x).
            tasks[:, 1] *= weight
            err = (goal - rel) * w  # (2, N, 3)
            step = _priority_step(J, lam2, err[0], err[1])
            biggest = np.maximum.reduce(np.abs(step), axis=1, keepdims=True)
            step *= np.minimum(1.0, self.settings.max_step_rad / np.maximum(biggest, 1e-12))
            theta = np.minimum(np.maximum(theta + step, jmin), jmax)
        # The damped null space is not exact: settle the foot back onto its target.
        return self.solve(theta, foot_targets, iterations=4, restart=False, joints_out=joints_out)

    def separate(self, angles: np.ndarray, foot_targets: np.ndarray, points: np.ndarray, directions: np.ndarray,
                 amounts: np.ndarray, iterations: int = 6, weight: float = 0.7,
                 joints_out: np.ndarray | None = None):
        """Move up to three points of each leg, each along its own direction, while keeping the foot on its
        target.

        Used to move a leg away from the legs it touches at several places at once (moving one contact away
        alone may press another one in): each contact is one scalar task, the leg's point ``points[:, c]``
        moved by ``amounts[:, c]`` along ``directions[:, c]`` (a contact that should only stay where it is:
        amount 0); the foot task first, the contacts (scaled by ``weight``) in its null space. (At most three:
        the contacts share the 3 x 3 system of :func:`_priority_step`; a contact not used: direction 0.)

        Parameters
        ----------
        angles : (N, B + 2) radians.  foot_targets : (N, 3) metres, body frame.
        points : (N, C) float, C <= 3: where on the chain, 0 (hip) .. B (foot); j + f is the point a share f
            along bone j (from chain point j to j + 1). Finite (a NaN has no place on the chain).
        directions : (N, C, 3) unit vectors (or 0), body frame.  amounts : (N, C) metres.
        iterations : damped steps of both tasks; weight : the contacts' weight against the foot's (1).
        joints_out : when given, (N, B + 1, 3) filled with the chain at the returned angles (as :meth:`solve`).

        Returns
        -------
        angles : (N, B + 2) inside the hard limits.  residual : (N,) foot distance to ``foot_targets``, metres.

        The damped null space is not exact: the foot is settled back onto its target last (four steps of
        :meth:`solve`), which may take back a little of the contacts' moves.
        """
        jmin, jmax = self.joint_min, self.joint_max
        theta = np.minimum(np.maximum(np.array(angles, float), jmin), jmax)
        n, c = points.shape
        if c > 3:
            raise ValueError(f"at most 3 contacts a leg, got {c}")
        lam2 = self._lambda2[:, None, None] * _eye(6)
        bones = self.lengths.shape[1]
        where = np.zeros((n, 3))
        where[:, :c] = points
        low = np.minimum(where.astype(int), bones - 1)  # (N, 3) the bone of each contact
        share = (where - low)[:, :, None, None]  # (N, 3, 1, 1) how far along it
        # (T, N) the tasks' chain points 0..B: the foot, each contact's bone start, then its bone end
        point = np.concatenate([np.full((1, n), bones), low.T, low.T + 1])
        # hinge h (at chain point h + 1) moves only the points beyond it
        fixed = (np.arange(bones - 1)[None, None, :] + 1 >= point[:, :, None])[:, :, None, :]  # (T, N, 1, B - 1)
        at = (np.arange(n) * (2 * (bones + 1)))[None, :, None] + np.array([0, bones + 1]) + point[:, :, None]
        direction = np.zeros((n, 3, 3))
        direction[:, :c] = directions
        direction *= weight
        amount = np.zeros((n, 3))
        amount[:, :c] = amounts
        amount *= weight
        planes = _LegPlanes(self.mounts, bones)
        cs = planes.cs
        axes = np.empty((n, 3, 3))  # rows: the three hip axes, body frame
        axes[:, 0] = planes.mz
        J = np.zeros((n, 6, bones + 2))
        chain = np.zeros((n, 2, bones + 1))  # the chain points 0 (the hip) .. B in the leg plane (y, z)
        start = None
        for _ in range(iterations):
            pitch_axis, ey, ez = planes.at(theta)
            np.add.accumulate(self._lengths_yz * cs[:, :, 3:], axis=2, out=chain[:, :, 1:])
            tyz = chain.take(at)  # (T, N, 2)
            rel = tyz[:, :, 0:1] * ey + tyz[:, :, 1:2] * ez  # (T, N, 3) each task's point from the hip
            axes[:, 1], axes[:, 2] = pitch_axis, ey
            hip = _hip_columns(axes, rel)  # (T, N, axis, component)
            dyz = np.where(fixed, 0.0, tyz[:, :, :, None] - chain[:, :, 1:-1])  # (T, N, 2, B - 1)
            hinge = ez[:, :, None] * dyz[:, :, 0, None, :] - ey[:, :, None] * dyz[:, :, 1, None, :]
            full = np.concatenate([hip.transpose(0, 1, 3, 2), hinge], axis=3)  # (T, N, 3, B + 2)
            # Each contact's point and Jacobian: its bone's ends' blended, (N, 3, 3) and (N, 3, 3, B + 2)
            ends = full[1:].reshape(2, 3, n, 3, bones + 2).transpose(0, 2, 1, 3, 4)
            contact = ends[0] + share * (ends[1] - ends[0])
            spot = rel[1:].reshape(2, 3, n, 3).transpose(0, 2, 1, 3)
            spot = spot[0] + share[..., 0] * (spot[1] - spot[0])  # (N, 3, 3)
            if start is None:
                start = spot.copy()
            J[:, :3] = full[0]
            J[:, 3:] = einsum("nci,ncij->ncj", direction, contact)  # each contact's row, weighted
            moved = einsum("nci,nci->nc", direction, spot - start)
            step = _priority_step(J, lam2, foot_targets - self.hips - rel[0], amount - moved)
            biggest = np.maximum.reduce(np.abs(step), axis=1, keepdims=True)
            step *= np.minimum(1.0, self.settings.max_step_rad / np.maximum(biggest, 1e-12))
            theta = np.minimum(np.maximum(theta + step, jmin), jmax)
        return self.solve(theta, foot_targets, iterations=4, restart=False, joints_out=joints_out)

    def subset(self, mask: np.ndarray) -> IKSolver:
        """A solver for the legs selected by ``mask`` (N,) bool (or an index array).

        The legs' arrays and the numbers worked out from them are taken from this solver (the same numbers
        :meth:`__init__` would work out again: each is a function of its own leg alone).
        """
        sub = IKSolver.__new__(IKSolver)
        for name in self.PER_LEG:
            setattr(sub, name, getattr(self, name)[mask])
        sub.settings = self.settings
        return sub
