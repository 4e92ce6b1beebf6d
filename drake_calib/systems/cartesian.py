"""Cartesian references: straight lines, circular arcs, dwells and waypoint sequences in time.

A :class:`CartesianPath` is a list of segments, each a closed-form curve of the commanded frame
in a frame M with a rest-to-rest time scaling s(t) ∈ [0, 1]:

* :class:`Line` — position ``p0 + s·(p1 − p0)``, orientation ``R0·exp(s·log(R0ᵀR1))`` (the
  geodesic, same s: a pure rotation is a Line between two poses with one origin).
* :class:`Arc` — position rotated about the axis n through the centre c by ``s·φ``;
  orientation constant (default) or turned with the arc.
* :class:`Dwell` — one pose held.

Time scalings (:class:`TimeScaling`): **min-jerk** ``s = 10τ³ − 15τ⁴ + 6τ⁵`` (τ = t/T; peak
speed 1.875·L/T, zero velocity and acceleration at both ends) and **trapezoid** (constant
acceleration a up to the cruise speed v, cruise, symmetric deceleration; T = L/v + v/a, or a
triangle with peak √(L·a) when L < v²/a). The ISO 9283 path tests (§8) ask for a stated constant
path speed: a trapezoid cruises at it; the insertion's approach/insert/retract moves are
min-jerk, as today's insertion.

:class:`CartesianReference` is the path as a Drake ``LeafSystem`` with no state: its outputs are
closed-form functions of the context time. **Why not a** ``TrajectorySource`` **of a**
``PiecewisePose``: a ``PiecewisePose`` interpolates knots (cubic position, slerp orientation), so
a circle or a min-jerk/trapezoid speed profile is only approximated between knots and its
velocity is the spline's; here position, velocity and acceleration are exact (tests compare
them with closed forms), the output port carries the active segment's index (the insertion needs
to know which phase it is in), and :meth:`CartesianPath.sample` gives the same commanded path
offline (ISO 9283 evaluation planes, figures).

**What is commanded.** The pose X_MR of the marker frame R (the frame the tracker measures and
the IK system reaches) in the frame M of the kinematic model in use — the tracker frame when the
model's ``X_MB`` is the base seen from the tracker, the robot's base frame when ``X_MB = I`` (the
insertion's convention). A tool point (e.g. the pin tip T at ``X_RT``) follows from poses
``X_MT·X_RT⁻¹``: build the waypoints of the tool, right-multiply them by ``invert(X_RT)`` (at a
constant orientation the tool point then moves on the same kind of line or arc).

:class:`SegmentGate` turns the reference's ``segment`` output into a 0/1 signal (1 while one of
the given segments is active): the insertion freezes the tracker guidance and latches its
correction with it while the pin enters its hole.

Pose vectors on ports have the layout of the tracker's ``measured_poses`` (7 values: x, y, z in
m, then the scalar-first unit quaternion qw, qx, qy, qz with qw ≥ 0): :func:`pose_to_vector`,
:func:`pose_from_vector`. Velocities are Drake's spatial-vector order ``[ω; v]``: angular
velocity of R in M, then the velocity of R's origin in M (``[α; a]`` for accelerations). SI units.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_calib.errors import InputError

PROFILES = ("min-jerk", "trapezoid")
_CONTINUITY_TOL = 1e-9     # m and rad: a segment must start where the previous one ended
POSE_SIZE = 7              # x, y, z, qw, qx, qy, qz (as the tracker's measured_poses)


def python_value() -> AbstractValue:
    """A cache entry's allocation for any Python object (``Value[object]``). Holds a
    placeholder, not None: Drake 1.58's ``AbstractValue.Make(None)`` raises."""
    return AbstractValue.Make(object())


# ---------------------------------------------------------------------- fast single-pose math
def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_exp(w) -> np.ndarray:
    """Rodrigues: the rotation matrix of the rotation vector ``w`` (3,), rad."""
    w = np.asarray(w, float)
    th = math.sqrt(float(w @ w))
    K = _skew(w)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / (th * th)) * (K @ K)


def rotation_log(R) -> np.ndarray:
    """The rotation vector (3,) of a rotation matrix (angle in [0, π]), accurate near π too."""
    R = np.asarray(R, float)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if c > -0.99:
        th = math.acos(min(1.0, c))
        k = 0.5 + th * th / 12.0 if th < 1e-4 else 0.5 * th / math.sin(th)
        return k * w
    th = math.acos(max(-1.0, c))               # near π: axis from the symmetric part
    B = 0.5 * (R + R.T) - c * np.eye(3)        # = (1 − c) u uᵀ
    i = int(np.argmax(np.diag(B)))
    u = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    if u @ w < 0:
        u = -u
    return th * u / np.linalg.norm(u)


def quaternion_from_matrix(R) -> np.ndarray:
    """Scalar-first unit quaternion (4,) of a rotation matrix, qw ≥ 0 (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a scalar-first quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_to_vector(X) -> np.ndarray:
    """The 7-vector (x, y, z, qw, qx, qy, qz) of a 4×4 pose."""
    X = np.asarray(X, float)
    return np.concatenate([X[:3, 3], quaternion_from_matrix(X[:3, :3])])


def pose_from_vector(v) -> np.ndarray:
    """The 4×4 pose of a 7-vector (x, y, z, qw, qx, qy, qz); NaN values give a NaN pose."""
    v = np.asarray(v, float)
    X = np.eye(4)
    if not np.all(np.isfinite(v)):
        return np.full((4, 4), np.nan)
    X[:3, :3], X[:3, 3] = matrix_from_quaternion(v[3:7]), v[:3]
    return X


def _check_pose(X, name: str) -> np.ndarray:
    X = np.array(X, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)) or not np.allclose(X[3], [0, 0, 0, 1]):
        raise InputError(f"{name}: need a finite 4×4 homogeneous transform")
    R = X[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) <= 0:
        raise InputError(f"{name}: rotation is not orthonormal with det +1 (to 1e-9)")
    return X


# ---------------------------------------------------------------------- time scalings
@dataclasses.dataclass(frozen=True)
class TimeScaling:
    """A rest-to-rest scaling s(t) from 0 to 1 over ``duration`` (s). ``profile`` is
    ``"min-jerk"`` or ``"trapezoid"``; ``ramp`` is the trapezoid's acceleration time (each end,
    ≤ duration/2; unused for min-jerk). Make them with :meth:`min_jerk`, :meth:`min_jerk_speed`,
    :meth:`trapezoid`."""

    duration: float
    profile: str = "min-jerk"
    ramp: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"time scaling: duration must be positive, got {self.duration}")
        if self.profile not in PROFILES:
            raise InputError(f"time scaling: profile must be one of {PROFILES}, got "
                             f"{self.profile!r}")
        if self.profile == "trapezoid" and not 0 < self.ramp <= 0.5 * self.duration + 1e-15:
            raise InputError(f"time scaling: trapezoid ramp must lie in (0, duration/2], got "
                             f"{self.ramp} for duration {self.duration}")

    @staticmethod
    def min_jerk(duration: float) -> "TimeScaling":
        """Min-jerk over ``duration`` s: peak ṡ = 1.875/T at t = T/2."""
        return TimeScaling(float(duration), "min-jerk")

    @staticmethod
    def min_jerk_speed(distance: float, peak_speed: float) -> "TimeScaling":
        """Min-jerk covering ``distance`` (m, or rad) with peak speed ``peak_speed``:
        T = 1.875·distance/peak_speed."""
        if not (distance > 0 and peak_speed > 0):
            raise InputError(f"min-jerk: distance and peak speed must be positive, got "
                             f"{distance}, {peak_speed}")
        return TimeScaling(1.875 * float(distance) / float(peak_speed), "min-jerk")

    @staticmethod
    def trapezoid(distance: float, speed: float, acceleration: float) -> "TimeScaling":
        """Trapezoidal speed over ``distance``: accelerate at ``acceleration`` to ``speed``,
        cruise, decelerate (units of distance: m or rad). A triangle with peak √(d·a) if the
        distance is shorter than speed²/acceleration."""
        if not (distance > 0 and speed > 0 and acceleration > 0):
            raise InputError(f"trapezoid: distance, speed and acceleration must be positive, got "
                             f"{distance}, {speed}, {acceleration}")
        v = min(float(speed), math.sqrt(distance * acceleration))
        ramp = v / acceleration
        return TimeScaling(distance / v + ramp, "trapezoid", ramp)

    @property
    def peak_rate(self) -> float:
        """max ṡ (1/s)."""
        if self.profile == "min-jerk":
            return 1.875 / self.duration
        return 1.0 / (self.duration - self.ramp)

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time t after the start; clamped outside [0, duration]."""
        T = self.duration
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= T:
            return 1.0, 0.0, 0.0
        if self.profile == "min-jerk":
            u = t / T
            return (u ** 3 * (10.0 + u * (-15.0 + 6.0 * u)),
                    30.0 * u * u * (1.0 - u) ** 2 / T,
                    60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T))
        ta = self.ramp
        v = 1.0 / (T - ta)            # cruise rate: the area of the trapezoid is 1
        a = v / ta
        if t < ta:
            return 0.5 * a * t * t, a * t, a
        if t <= T - ta:
            return 0.5 * a * ta * ta + v * (t - ta), v, 0.0
        r = T - t
        return 1.0 - 0.5 * a * r * r, a * r, -a


# ---------------------------------------------------------------------- segments
@dataclasses.dataclass(frozen=True, eq=False)
class Line:
    """From pose ``start`` to pose ``end`` (4×4 in M): straight position, geodesic orientation,
    both with the same s(t) of ``timing``."""

    start: np.ndarray
    end: np.ndarray
    timing: TimeScaling

    def __post_init__(self):
        object.__setattr__(self, "start", _check_pose(self.start, "Line.start"))
        object.__setattr__(self, "end", _check_pose(self.end, "Line.end"))
        w = rotation_log(self.start[:3, :3].T @ self.end[:3, :3])
        object.__setattr__(self, "_w_M", self.start[:3, :3] @ w)        # R0·w: axis·angle in M
        object.__setattr__(self, "_w_body", w)
        object.__setattr__(self, "_dp", self.end[:3, 3] - self.start[:3, 3])

    @property
    def duration(self) -> float:
        return self.timing.duration

    @property
    def length(self) -> float:
        """Distance travelled by the origin (m)."""
        return float(np.linalg.norm(self._dp))

    def evaluate(self, t: float):
        """(X (4×4), V = [ω; v] (6,), A = [α; a] (6,)) at time t after the segment's start."""
        s, sd, sdd = self.timing(t)
        X = np.eye(4)
        X[:3, :3] = self.start[:3, :3] @ rotation_exp(s * self._w_body)
        X[:3, 3] = self.start[:3, 3] + s * self._dp
        return X, np.concatenate([sd * self._w_M, sd * self._dp]), \
            np.concatenate([sdd * self._w_M, sdd * self._dp])


@dataclasses.dataclass(frozen=True, eq=False)
class Arc:
    """From pose ``start``, the origin turns by ``angle`` (rad, right-handed about the unit
    ``axis`` in M) on the circle about ``center`` (m, in M; ``start``'s origin − center must be
    normal to the axis). ``turn_tool=False`` keeps the orientation; True turns it with the arc."""

    start: np.ndarray
    center: np.ndarray
    axis: np.ndarray
    angle: float
    timing: TimeScaling
    turn_tool: bool = False

    def __post_init__(self):
        object.__setattr__(self, "start", _check_pose(self.start, "Arc.start"))
        c = np.array(self.center, dtype=float).reshape(-1)
        n = np.array(self.axis, dtype=float).reshape(-1)
        if c.shape != (3,) or n.shape != (3,) or not (np.all(np.isfinite(c))
                                                       and np.all(np.isfinite(n))):
            raise InputError("Arc: center and axis must be three finite numbers each")
        if not np.linalg.norm(n) > 1e-12:
            raise InputError("Arc: the axis must not be zero")
        n = n / np.linalg.norm(n)
        r = self.start[:3, 3] - c
        if abs(r @ n) > 1e-9 * max(1.0, np.linalg.norm(r)):
            raise InputError(f"Arc: start − center must be normal to the axis (component "
                             f"{r @ n:.3g} m along it)")
        if not np.linalg.norm(r) > 0:
            raise InputError("Arc: the start lies on the centre (radius 0)")
        if not (math.isfinite(self.angle) and self.angle != 0):
            raise InputError(f"Arc: angle must be finite and non-zero, got {self.angle}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "axis", n)
        object.__setattr__(self, "_r0", r)

    @property
    def duration(self) -> float:
        return self.timing.duration

    @property
    def radius(self) -> float:
        return float(np.linalg.norm(self._r0))

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return abs(self.angle) * self.radius

    @property
    def end(self) -> np.ndarray:
        return self.evaluate(self.duration)[0]

    def evaluate(self, t: float):
        """(X, V = [ω; v], A = [α; a]) at time t after the segment's start."""
        s, sd, sdd = self.timing(t)
        n, phi = self.axis, self.angle
        Rn = rotation_exp(s * phi * n)
        r = Rn @ self._r0
        nxr = np.cross(n, r)
        X = np.eye(4)
        X[:3, 3] = self.center + r
        X[:3, :3] = (Rn @ self.start[:3, :3]) if self.turn_tool else self.start[:3, :3]
        w, wd = sd * phi, sdd * phi
        v = w * nxr
        a = wd * nxr + w * w * np.cross(n, nxr)
        k = 1.0 if self.turn_tool else 0.0
        return X, np.concatenate([k * w * n, v]), np.concatenate([k * wd * n, a])


@dataclasses.dataclass(frozen=True, eq=False)
class Dwell:
    """``pose`` held for ``duration`` s."""

    pose: np.ndarray
    duration: float

    def __post_init__(self):
        object.__setattr__(self, "pose", _check_pose(self.pose, "Dwell.pose"))
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"Dwell: duration must be positive, got {self.duration}")

    @property
    def start(self) -> np.ndarray:
        return self.pose

    @property
    def end(self) -> np.ndarray:
        return self.pose

    @property
    def length(self) -> float:
        return 0.0

    def evaluate(self, t: float):
        return self.pose.copy(), np.zeros(6), np.zeros(6)


# ---------------------------------------------------------------------- the path
class CartesianPath:
    """Segments played one after the other from ``start_time`` (s); before it the first pose is
    held, after the end the last one. Each segment must start where the previous one ended
    (1e-9 m / rad)."""

    def __init__(self, segments: Sequence, start_time: float = 0.0):
        self.segments = tuple(segments)
        if not self.segments:
            raise InputError("CartesianPath: need at least one segment")
        if not math.isfinite(start_time):
            raise InputError("CartesianPath: start_time must be finite")
        for k, (a, b) in enumerate(zip(self.segments, self.segments[1:])):
            Xa, Xb = a.end, b.start
            dp = float(np.linalg.norm(Xa[:3, 3] - Xb[:3, 3]))
            dr = float(np.linalg.norm(rotation_log(Xa[:3, :3].T @ Xb[:3, :3])))
            if dp > _CONTINUITY_TOL or dr > _CONTINUITY_TOL:
                raise InputError(f"CartesianPath: segment {k + 1} starts {dp:.3g} m / "
                                 f"{dr:.3g} rad away from the end of segment {k}")
        self.start_time = float(start_time)
        self.breaks = self.start_time + np.concatenate(
            [[0.0], np.cumsum([s.duration for s in self.segments])])

    @property
    def end_time(self) -> float:
        return float(self.breaks[-1])

    @property
    def duration(self) -> float:
        return float(self.breaks[-1] - self.breaks[0])

    @property
    def start(self) -> np.ndarray:
        return self.segments[0].start

    @property
    def end(self) -> np.ndarray:
        return self.segments[-1].end

    def segment_index(self, t: float) -> int:
        """The active segment at time t: −1 before the start, len(segments) after the end."""
        if t < self.breaks[0]:
            return -1
        if t >= self.breaks[-1]:
            return len(self.segments)
        return int(np.searchsorted(self.breaks, t, side="right")) - 1

    def evaluate(self, t: float):
        """(X (4×4), V = [ω; v] (6,), A (6,)) of the commanded frame at time t."""
        k = self.segment_index(t)
        if k < 0:
            return self.start.copy(), np.zeros(6), np.zeros(6)
        if k >= len(self.segments):
            return self.end.copy(), np.zeros(6), np.zeros(6)
        return self.segments[k].evaluate(t - self.breaks[k])

    def sample(self, times) -> np.ndarray:
        """(N, 4, 4) commanded poses at ``times``."""
        return np.array([self.evaluate(float(t))[0] for t in np.asarray(times, float)])


def waypoint_path(poses: Sequence, durations: Sequence[float], *, profile: str = "min-jerk",
                  start_time: float = 0.0) -> CartesianPath:
    """Rest-to-rest moves through ``poses`` (N + 1 poses 4×4 in M), move k taking
    ``durations[k]`` s with ``profile`` (``min-jerk``; or ``trapezoid`` with a ramp of a quarter
    of the move). Two equal consecutive poses make a :class:`Dwell`."""
    poses = [_check_pose(X, f"waypoint {k}") for k, X in enumerate(poses)]
    durations = [float(d) for d in durations]
    if len(poses) < 2 or len(durations) != len(poses) - 1:
        raise InputError(f"waypoint_path: need N + 1 poses and N durations, got {len(poses)} "
                         f"poses and {len(durations)} durations")
    segs = []
    for a, b, T in zip(poses, poses[1:], durations):
        if (np.linalg.norm(a[:3, 3] - b[:3, 3]) <= _CONTINUITY_TOL
                and np.linalg.norm(rotation_log(a[:3, :3].T @ b[:3, :3])) <= _CONTINUITY_TOL):
            segs.append(Dwell(a, T))
        else:
            timing = (TimeScaling.min_jerk(T) if profile == "min-jerk" else
                      TimeScaling(T, profile, 0.25 * T))
            segs.append(Line(a, b, timing))
    return CartesianPath(segs, start_time)


def approach_insert_retract(X_MR_inserted, axis_M, approach: float, *, insert_time: float,
                            hold_time: float) -> tuple[list, list]:
    """Waypoints and durations of one hole: from ``approach`` m back along ``axis_M`` (the hole
    axis in M, pointing out of the hole), insert to ``X_MR_inserted`` (the marker pose with the
    pin in the hole) in ``insert_time`` s, hold ``hold_time`` s, retract to the approach pose in
    ``insert_time`` s. Returns ``(poses, durations)`` starting at the approach pose: prepend the
    move from wherever the robot is, append the next hole's, then :func:`waypoint_path`."""
    X_in = _check_pose(X_MR_inserted, "X_MR_inserted")
    n = np.asarray(axis_M, float).reshape(3)
    if not np.linalg.norm(n) > 0 or not approach > 0:
        raise InputError("approach_insert_retract: need a non-zero axis and approach > 0")
    X_up = X_in.copy()
    X_up[:3, 3] += approach * n / np.linalg.norm(n)
    return [X_up, X_in, X_in, X_up], [insert_time, hold_time, insert_time]


# ---------------------------------------------------------------------- the system
class CartesianReference(LeafSystem):
    """A :class:`CartesianPath` as a source of the commanded marker pose, its velocity and its
    acceleration (see the module docstring for frames and layouts).

    .. pydrake_system::

        name: CartesianReference
        output_ports:
        - X_MR
        - V_MR
        - A_MR
        - segment

    ``X_MR``: 7 values, the commanded pose of the marker frame R in M (x, y, z in m; qw, qx,
    qy, qz). ``V_MR``: 6 values ``[ω; v]``, angular velocity of R and velocity of its origin, in
    M (rad/s, m/s). ``A_MR``: 6 values ``[α; a]``, their time derivatives (rad/s², m/s²).
    ``segment``: 1 value, the index of the active segment (−1 before the path, the number of
    segments after it).

    No state: every output is a closed-form function of the context time, exact at any instant.
    """

    def __init__(self, path: CartesianPath):
        super().__init__()
        if not isinstance(path, CartesianPath):
            raise TypeError(f"path must be a CartesianPath, got {type(path).__name__}")
        self._path = path
        self._value = self.DeclareCacheEntry(
            "path value", ValueProducer(allocate=python_value,
                                        calc=self._calc_value), {self.time_ticket()})
        deps = {self._value.ticket()}
        self._pose_port = self.DeclareVectorOutputPort(
            "X_MR", BasicVector(POSE_SIZE),
            lambda c, o: o.SetFromVector(self._value.Eval(c)[0]), deps)
        self._velocity_port = self.DeclareVectorOutputPort(
            "V_MR", BasicVector(6), lambda c, o: o.SetFromVector(self._value.Eval(c)[1]), deps)
        self._acceleration_port = self.DeclareVectorOutputPort(
            "A_MR", BasicVector(6), lambda c, o: o.SetFromVector(self._value.Eval(c)[2]), deps)
        self._segment_port = self.DeclareVectorOutputPort(
            "segment", BasicVector(1), lambda c, o: o.SetFromVector([self._value.Eval(c)[3]]),
            deps)

    def _calc_value(self, context, value):
        t = context.get_time()
        X, V, A = self._path.evaluate(t)
        value.set_value((pose_to_vector(X), V, A, float(self._path.segment_index(t))))

    @property
    def path(self) -> CartesianPath:
        return self._path

    def set_path(self, path: CartesianPath) -> None:
        """Replace the path, as ``TrajectorySource.UpdateTrajectory`` does: for every context
        (the path is not Context state), so one Diagram can play one path per run."""
        if not isinstance(path, CartesianPath):
            raise TypeError(f"path must be a CartesianPath, got {type(path).__name__}")
        self._path = path

    def get_pose_output_port(self):
        """``X_MR`` (7)."""
        return self._pose_port

    def get_velocity_output_port(self):
        """``V_MR`` (6, [ω; v])."""
        return self._velocity_port

    def get_acceleration_output_port(self):
        """``A_MR`` (6, [α; a])."""
        return self._acceleration_port

    def get_segment_output_port(self):
        """``segment`` (1)."""
        return self._segment_port


class SegmentGate(LeafSystem):
    """1 while the active segment of a :class:`CartesianReference` is one of ``segments``, else
    0 — e.g. the ``freeze`` of the tracker guidance while a pin enters its hole.

    .. pydrake_system::

        name: SegmentGate
        input_ports:
        - segment
        output_ports:
        - gate

    ``segment``: 1 value, the reference's ``segment`` output. ``gate``: 1 value, 0 or 1 (direct
    feedthrough, no state)."""

    def __init__(self, segments):
        super().__init__()
        self._segments = frozenset(int(k) for k in segments)
        self._input = self.DeclareVectorInputPort("segment", 1)
        self.DeclareVectorOutputPort(
            "gate", BasicVector(1), lambda c, o: o.SetFromVector(
                [1.0 if int(round(self._input.Eval(c)[0])) in self._segments else 0.0]))

    @property
    def segments(self) -> frozenset:
        return self._segments
