"""Smooth walking trajectories for the synthetic scenes.

Every sequence is one walk around a closed *lane*: a superellipse ``|x/a|^n + |y/b|^n = 1`` around the
scene centre whose half extents ``(a, b)`` are interpolated between an inner and an outer lane, with a
slow radial wobble. Test lanes lie between training lanes (the courtyard: ten training lanes at
fractions 0, 1/9, ..., 1 of the way out, test lanes at 1/6, 1/2 and 5/6, each halfway between two), and
lanes are walked in alternating directions, so test positions are never on a training path but are
surrounded by training data; ``min_train_test_distance`` measures the gap.

With ``return_walks`` every training lane is walked a second time, in the opposite direction and with
its own phases, so that every place of a training lane is seen in both directions of view, as the test
walks see it (one way or the other).

Along a walk (arc length ``s``, metres): the camera is at eye height ``height + bob sin(2 pi s / step)``;
its heading follows the walking direction plus two slow look-around oscillations and a bias towards the
centre; pitch and roll oscillate slowly. Frames are spaced evenly along the arc. No randomness: every
phase is a fixed function of the lane index, so trajectories are the same on every machine (float64).

Polyline walks (:class:`PolylineWalks`, :func:`polyline_sequences`) are walks of another kind, for a test
split unlike the training walks (``synthetic_scene/courtyard_unlike``): straight segments between given
waypoints (e.g. diagonal crossings of the square, bent around the monument), at their own eye height, the
view turned by a fixed yaw from the walking direction (0 looks along the walk, +-90 sideways).

Lane walks (:class:`LaneWalks`) are more walks made like the test walks, for a larger test split
(``synthetic_scene/courtyard_many_walks``): given lanes, heights and directions, each walk with phases of its
own (lane indices after every other walk's), so the training, validation and usual test walks are unchanged.

Frames: world z up, metres, radians internally; rotations via ``camera.look_rotation`` (OpenCV camera).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from datasets import rotations as rotations_lib
from datasets.synthetic_scene import camera


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Lane geometry and motion parameters (lengths in metres, angles in degrees).

    Attributes:
      center: (x, y) of the lane centre.
      inner, outer: (a, b) half extents of the innermost and outermost lanes.
      exponent: superellipse exponent ``n`` (2 = ellipse, larger = squarer).
      train_lanes, test_lanes: lane fractions in [0, 1] between inner and outer, one sequence each.
      train_heights, test_heights: eye height of each lane's walker (m above the floor).
      train_frames, test_frames: total frames per split, shared between lanes in proportion to length.
      validation_lanes, validation_heights, validation_frames: an optional third split, ``validation``, of
        walks made like the test walks (lanes between training lanes, their own phases), so that a model's
        settings and its uncertainty calibration can be chosen on frames as far from training as test's;
        empty (the default): no such split.
      wobble, wobble_cycles: radial wobble amplitude (m) and number of wobble periods per lap.
      return_walks: also walk every training lane in the opposite direction (see the module docstring).
      yaw_amp, yaw_period: two look-around oscillations (deg, m of walking).
      inward_bias: constant yaw towards the lane centre (deg).
      pitch_mean, pitch_amp, pitch_period; roll_amp, roll_period: (deg, m).
      bob, step: vertical head bob (m) and step length (m).
    """

    center: tuple[float, float]
    inner: tuple[float, float]
    outer: tuple[float, float]
    train_lanes: tuple[float, ...]
    test_lanes: tuple[float, ...]
    train_heights: tuple[float, ...]
    test_heights: tuple[float, ...]
    train_frames: int
    test_frames: int
    exponent: float = 4.0
    wobble: float = 0.1
    wobble_cycles: int = 3
    yaw_amp: tuple[float, float] = (25.0, 8.0)
    yaw_period: tuple[float, float] = (20.0, 6.0)
    inward_bias: float = 0.0
    pitch_mean: float = 0.0
    pitch_amp: float = 5.0
    pitch_period: float = 9.0
    roll_amp: float = 2.0
    roll_period: float = 7.0
    bob: float = 0.02
    step: float = 0.7
    return_walks: bool = False
    validation_lanes: tuple[float, ...] = ()
    validation_heights: tuple[float, ...] = ()
    validation_frames: int = 0


@dataclasses.dataclass(frozen=True)
class Sequence:
    """One walk: ``name``, positions (n, 3) camera centres (world, m), rotations (n, 3, 3) camera-to-world,
    quaternions (n, 4) wxyz with w >= 0, and the arc length walked at each frame (n,) (m)."""

    name: str
    positions: np.ndarray
    rotations: np.ndarray
    quaternions: np.ndarray
    arc: np.ndarray


def _lane_curve(cfg: TrajectoryConfig, fraction: float, lane_index: int, samples: int = 16384):
    """Dense closed lane polyline (samples, 2) and its cumulative arc length (samples + 1,)."""
    a = np.asarray(cfg.inner) + fraction * (np.asarray(cfg.outer) - np.asarray(cfg.inner))
    theta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    e = 2.0 / cfg.exponent
    unit = np.stack([np.sign(c) * np.abs(c) ** e, np.sign(s) * np.abs(s) ** e], axis=-1)
    phase = 2.0 * np.pi * ((0.618034 * (lane_index + 1)) % 1.0)
    scale = 1.0 + (cfg.wobble / float(np.mean(a))) * np.sin(cfg.wobble_cycles * theta + phase)
    pts = np.asarray(cfg.center) + scale[:, None] * unit * a
    seg = np.linalg.norm(np.diff(np.concatenate([pts, pts[:1]]), axis=0), axis=-1)
    return pts, np.concatenate([[0.0], np.cumsum(seg)])


def lane_fraction(cfg: TrajectoryConfig, xy: np.ndarray, iterations: int = 60) -> np.ndarray:
    """``(*batch,)`` lane fraction of each point ``xy (*batch, 2)`` (world metres): the ``f`` whose lane
    superellipse ``|(x - cx) / a(f)|^n + |(y - cy) / b(f)|^n = 1``, ``(a, b)(f) = inner + f (outer - inner)``,
    passes through the point (0 = inner lane, 1 = outer; the radial wobble is ignored, so a walk on lane
    ``f`` reads within about ``wobble / |outer - inner|`` of ``f``). Points beyond the lanes get values
    outside ``[0, 1]``; the centre itself, inside every lane, gets the smallest ``f`` with positive half
    extents. Bisection in float64, for reading where a predicted or true camera is across the lane band.
    """
    xy = np.asarray(xy, np.float64)
    inner, outer = np.asarray(cfg.inner, np.float64), np.asarray(cfg.outer, np.float64)
    if not np.all(outer > inner):
        raise ValueError(f"lane_fraction: needs outer > inner half extents, got inner {cfg.inner}, outer {cfg.outer}")
    d = np.abs(xy - np.asarray(cfg.center, np.float64))

    def outside(f):  # > 0 where the point lies outside lane f
        a = inner + f[..., None] * (outer - inner)
        return np.sum((d / a) ** cfg.exponent, axis=-1) - 1.0

    low = np.full(xy.shape[:-1], float(np.max(-inner / (outer - inner))) + 1e-9)
    high = np.ones(xy.shape[:-1])
    for _ in range(64):  # grow the bracket until every point is inside its upper lane
        beyond = outside(high) > 0
        if not beyond.any():
            break
        high = np.where(beyond, 2.0 * high + 1.0, high)
    centre = outside(low) <= 0
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        out = outside(mid) > 0
        low, high = np.where(out, mid, low), np.where(out, high, mid)
    return np.where(centre, low, 0.5 * (low + high))


def _interp_closed(pts, cum, s):
    """Point(s) (…, 2) at arc length(s) ``s`` (taken modulo the lap length) on a closed polyline."""
    length = cum[-1]
    s = np.mod(s, length)
    closed = np.concatenate([pts, pts[:1]])
    return np.stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])], axis=-1)


def _split_counts(lengths, total):
    """Integer frame counts proportional to ``lengths`` summing to ``total`` (largest remainder)."""
    raw = np.asarray(lengths) / np.sum(lengths) * total
    counts = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - counts), kind="stable")[: total - counts.sum()]:
        counts[i] += 1
    return counts


@dataclasses.dataclass(frozen=True)
class _WalkPlan:
    """One walk to make: lane ``fraction``, eye ``height`` (m), ``lane_index`` (seeds the phases) and
    direction."""

    fraction: float
    height: float
    lane_index: int
    clockwise: bool


def _walk(cfg: TrajectoryConfig, name: str, plan: _WalkPlan, n: int) -> Sequence:
    fraction, lane_index, clockwise = plan.fraction, plan.lane_index, plan.clockwise
    pts, cum = _lane_curve(cfg, fraction, lane_index)
    length = cum[-1]
    k = lane_index + 1
    start = length * ((0.381966 * k) % 1.0)
    walked = (np.arange(n) + 0.5) * length / n
    direction = -1.0 if clockwise else 1.0
    s = start + direction * walked
    xy = _interp_closed(pts, cum, s)
    ds = 0.05
    ahead = _interp_closed(pts, cum, s + direction * ds) - _interp_closed(pts, cum, s - direction * ds)
    heading = np.arctan2(ahead[:, 1], ahead[:, 0])
    ph = [2.0 * np.pi * ((0.7548777 * k * (j + 1)) % 1.0) for j in range(5)]
    deg = np.deg2rad
    # Walking counter-clockwise (direction +1) the centre is on the left, i.e. at larger yaw.
    yaw = (heading + deg(cfg.inward_bias) * direction
           + deg(cfg.yaw_amp[0]) * np.sin(2 * np.pi * walked / cfg.yaw_period[0] + ph[0])
           + deg(cfg.yaw_amp[1]) * np.sin(2 * np.pi * walked / cfg.yaw_period[1] + ph[1]))
    pitch = deg(cfg.pitch_mean) + deg(cfg.pitch_amp) * np.sin(2 * np.pi * walked / cfg.pitch_period + ph[2])
    roll = deg(cfg.roll_amp) * np.sin(2 * np.pi * walked / cfg.roll_period + ph[3])
    z = plan.height + cfg.bob * np.sin(2 * np.pi * walked / cfg.step + ph[4])
    positions = np.concatenate([xy, z[:, None]], axis=-1)
    rotations = camera.look_rotation(yaw, pitch, roll)
    return Sequence(name=name, positions=positions, rotations=rotations,
                    quaternions=rotations_lib.quaternion_from_matrix(rotations), arc=walked)


def _plans(cfg: TrajectoryConfig) -> dict[str, list[_WalkPlan]]:
    """The walks of each split, in sequence order.

    Lane index counts train and test lanes together (train first), then the return walks, then the
    validation lanes, so every walk has its own phases and neither the test walks nor the training walks
    depend on ``return_walks`` or the validation lanes.
    Directions alternate within each split, test and validation lanes starting the other way round; return
    walk ``i`` (sequence ``train_{L+i}`` of ``L`` training lanes) goes the opposite way of ``train_{i}``.
    """
    n_train, n_test = len(cfg.train_lanes), len(cfg.test_lanes)
    train = [_WalkPlan(f, h, i, bool(i % 2)) for i, (f, h) in enumerate(zip(cfg.train_lanes, cfg.train_heights))]
    if cfg.return_walks:
        train += [dataclasses.replace(p, lane_index=n_train + n_test + i, clockwise=not p.clockwise) for i, p in enumerate(train)]
    test = [_WalkPlan(f, h, n_train + i, not bool(i % 2)) for i, (f, h) in enumerate(zip(cfg.test_lanes, cfg.test_heights))]
    plans = {"train": train, "test": test}
    if cfg.validation_lanes:
        first = len(train) + n_test
        plans["validation"] = [_WalkPlan(f, h, first + i, not bool(i % 2))
                               for i, (f, h) in enumerate(zip(cfg.validation_lanes, cfg.validation_heights))]
    return plans


_FRAMES = {"train": "train_frames", "test": "test_frames", "validation": "validation_frames"}  # per split


@dataclasses.dataclass(frozen=True)
class LaneWalks:
    """A test split of lane walks made like ``TrajectoryConfig``'s test walks, with phases of their own.

    Attributes:
      lanes: lane fraction of each walk in [0, 1] (a lane may be walked several times).
      heights: eye height of each walk (m above the floor).
      clockwise: the walking direction of each walk (seen from above).
      frames: total frames, shared between the walks in proportion to their lengths.
    Walk ``i``'s lane index (which seeds its start point and oscillation phases) is ``first + i``, ``first``
    the number of the trajectory's other walks (training with return walks, test, validation), so no two
    walks share phases and the trajectory's own walks do not depend on these.
    """

    lanes: tuple[float, ...]
    heights: tuple[float, ...]
    clockwise: tuple[bool, ...]
    frames: int


def lane_walk_plans(cfg: TrajectoryConfig, walks: LaneWalks) -> list[_WalkPlan]:
    """The plans of ``walks`` on ``cfg``'s lanes (:class:`LaneWalks`); refuses mismatched lengths."""
    if not len(walks.lanes) == len(walks.heights) == len(walks.clockwise) or not walks.lanes:
        raise ValueError(f"LaneWalks: need one height and one direction per lane, got {len(walks.lanes)} lanes, "
                         f"{len(walks.heights)} heights, {len(walks.clockwise)} directions")
    if walks.frames < len(walks.lanes):
        raise ValueError(f"LaneWalks: frames = {walks.frames}, expected at least one per walk ({len(walks.lanes)})")
    first = sum(len(plans) for plans in _plans(cfg).values())
    return [_WalkPlan(float(f), float(h), first + i, bool(c))
            for i, (f, h, c) in enumerate(zip(walks.lanes, walks.heights, walks.clockwise))]


def _lane_sequences(cfg: TrajectoryConfig, split: str, plans: list[_WalkPlan], total: int) -> list[Sequence]:
    counts = _split_counts([_lane_curve(cfg, p.fraction, p.lane_index)[1][-1] for p in plans], total)
    return [_walk(cfg, f"{split}_{i:02d}", p, int(n)) for i, (p, n) in enumerate(zip(plans, counts))]


def make_sequences(cfg: TrajectoryConfig,
                   test_walks: PolylineWalks | LaneWalks | None = None) -> dict[str, list[Sequence]]:
    """All walks of a scene: ``{"train": [train_00, ...], "test": [test_00, ...]}``, plus
    ``"validation": [validation_00, ...]`` when ``cfg.validation_lanes`` is set.

    Each split's ``train_frames`` / ``test_frames`` / ``validation_frames`` are shared among its walks in
    proportion to their lengths (see :func:`_plans` for the walks, their phases and directions). With
    ``test_walks`` the test split is :func:`polyline_sequences` of it (:class:`PolylineWalks`) or its lane
    walks (:class:`LaneWalks`) instead of ``cfg``'s test lanes (``cfg.test_*`` then only count towards the
    lane indices); the training and validation walks are the same either way.
    """
    for split in _FRAMES:
        lanes, heights = getattr(cfg, f"{split}_lanes"), getattr(cfg, f"{split}_heights")
        if len(lanes) != len(heights):
            raise ValueError(f"TrajectoryConfig: need one height per lane ({split}_lanes has {len(lanes)}, "
                             f"{split}_heights {len(heights)})")
    if cfg.validation_lanes and cfg.validation_frames < len(cfg.validation_lanes):
        raise ValueError(f"TrajectoryConfig: validation_frames = {cfg.validation_frames}, expected at least one "
                         f"frame per validation lane ({len(cfg.validation_lanes)})")
    out = {}
    for split, plans in _plans(cfg).items():
        if split == "test" and isinstance(test_walks, PolylineWalks):
            out[split] = polyline_sequences(test_walks, split)
        elif split == "test" and isinstance(test_walks, LaneWalks):
            out[split] = _lane_sequences(cfg, split, lane_walk_plans(cfg, test_walks), test_walks.frames)
        else:
            out[split] = _lane_sequences(cfg, split, plans, getattr(cfg, _FRAMES[split]))
    return out


@dataclasses.dataclass(frozen=True)
class PolylineWalk:
    """One walk along straight segments (lengths in metres, angles in degrees).

    Attributes:
      waypoints: (x, y) of the path's corners, walked in order (at least two).
      height: eye height (m above the ground), plus the head bob of :class:`PolylineWalks`.
      look: yaw of the view from the walking direction, counter-clockwise seen from above (0 looks along
        the walk, +90 to the walker's left, -90 to the right).
      pitch: elevation of the view above the horizon.
    """

    waypoints: tuple[tuple[float, float], ...]
    height: float
    look: float = 0.0
    pitch: float = 0.0


@dataclasses.dataclass(frozen=True)
class PolylineWalks:
    """A split of polyline walks (:func:`polyline_sequences`).

    Attributes:
      walks: one sequence each, in order.
      frames: total frames, shared between the walks in proportion to their lengths.
      turn: the walking direction at arc length ``s`` is that of the chord from ``s - turn`` to ``s + turn``
        (clamped to the path), so the view turns smoothly over about ``2 turn`` metres at a corner (m).
      bob, step: vertical head bob (m) and step length (m), as for the lanes.
    """

    walks: tuple[PolylineWalk, ...]
    frames: int
    turn: float
    bob: float
    step: float


def _polyline(waypoints) -> tuple[np.ndarray, np.ndarray]:
    """Corners (k, 2) of an open polyline and their cumulative arc length (k,) (m)."""
    pts = np.asarray(waypoints, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"PolylineWalk: waypoints must be at least two (x, y) pairs, got {waypoints!r}")
    return pts, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=-1))])


def _interp_open(pts, cum, s):
    """Point(s) (…, 2) at arc length(s) ``s`` (clamped to the ends) on an open polyline."""
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=-1)


def _polyline_walk(cfg: PolylineWalks, walk: PolylineWalk, name: str, n: int) -> Sequence:
    pts, cum = _polyline(walk.waypoints)
    walked = (np.arange(n) + 0.5) * cum[-1] / n  # frames evenly spaced, as on the lanes
    ahead = _interp_open(pts, cum, walked + cfg.turn) - _interp_open(pts, cum, walked - cfg.turn)
    yaw = np.arctan2(ahead[:, 1], ahead[:, 0]) + np.deg2rad(walk.look)
    z = walk.height + cfg.bob * np.sin(2 * np.pi * walked / cfg.step)
    rotations = camera.look_rotation(yaw, np.full(n, np.deg2rad(walk.pitch)), np.zeros(n))
    return Sequence(name=name, positions=np.concatenate([_interp_open(pts, cum, walked), z[:, None]], axis=-1),
                    rotations=rotations, quaternions=rotations_lib.quaternion_from_matrix(rotations), arc=walked)


def polyline_sequences(cfg: PolylineWalks, split: str = "test") -> list[Sequence]:
    """The walks of ``cfg`` as sequences ``<split>_00, ...``: frames evenly spaced along each walk, the
    camera at ``height + bob sin(2 pi s / step)`` looking ``look`` degrees off the (smoothed) walking
    direction, ``pitch`` up, no roll. Deterministic (no phases, no randomness)."""
    counts = _split_counts([_polyline(w.waypoints)[1][-1] for w in cfg.walks], cfg.frames)
    return [_polyline_walk(cfg, w, f"{split}_{i:02d}", int(n)) for i, (w, n) in enumerate(zip(cfg.walks, counts))]


def min_train_test_distance(sequences: dict[str, list[Sequence]], split: str = "test") -> float:
    """Smallest 3D distance (m) between any train camera centre and any camera centre of ``split``."""
    train = np.concatenate([s.positions for s in sequences["train"]])
    test = np.concatenate([s.positions for s in sequences[split]])
    best = np.inf
    for chunk in np.array_split(test, max(1, len(test) // 256)):
        d = np.linalg.norm(chunk[:, None, :] - train[None, :, :], axis=-1)
        best = min(best, float(d.min()))
    return best


# Ten training lanes 1/9 apart (0.56 m across at the ends, 0.39 m along the sides), each walked both ways;
# the test lanes lie halfway between two. 1500 training frames: 0.76 m apart along the walks. The validation
# lanes (1.5.0) are made like the test lanes, halfway between two training lanes: every halfway point that is
# not a test lane (1, 5, 7, 11, 13, 17 eighteenths against the test's 3, 9, 15), at heights inside the
# training range, so their distances to training are the test walks' (not the 0.07 m of a held-out reverse
# walk) and they span the same lanes, inner to outer, with twice the test's frames.
COURTYARD = TrajectoryConfig(
    center=(0.0, 0.0), inner=(7.5, 5.5), outer=(12.5, 9.0), exponent=2.5,
    train_lanes=tuple(k / 9 for k in range(10)), test_lanes=(1 / 6, 0.5, 5 / 6),
    train_heights=(1.70, 1.62, 1.76, 1.66, 1.73, 1.64, 1.69, 1.75, 1.63, 1.71),
    test_heights=(1.68, 1.72, 1.64),
    train_frames=1500, test_frames=350,
    wobble=0.04, wobble_cycles=3, yaw_amp=(24.0, 6.0), yaw_period=(30.0, 9.0), inward_bias=0.0,
    pitch_mean=1.0, pitch_amp=4.0, pitch_period=11.0, roll_amp=2.0, roll_period=8.0, bob=0.025, step=0.75,
    return_walks=True,
    validation_lanes=(1 / 18, 5 / 18, 7 / 18, 11 / 18, 13 / 18, 17 / 18),
    validation_heights=(1.67, 1.74, 1.71, 1.63, 1.65, 1.69), validation_frames=700,
)

# Test walks unlike the courtyard's training walks (``synthetic_scene/courtyard_unlike``): the square's two
# diagonals, each walked both ways from inside the trees at the corners (x = +-13 m, y = +-9.75 m, out past
# the outermost lane) through the inner lane's interior, bent around the monument through a point 4 m to
# one side of it (each walk another side, >= 1.7 m from any box). Eye heights 1.1 m and 2.5 m (training:
# 1.62-1.76 m; 1.1 keeps the 1.0 m clearance above the ground with the bob); two walks look along the walk,
# two look sideways (+-90 deg; training looks along it, within +-30 deg). 336 frames, 0.4 m apart.
COURTYARD_UNLIKE_TEST = PolylineWalks(
    walks=(
        PolylineWalk(waypoints=((-13.0, -9.75), (2.4, -3.2), (13.0, 9.75)), height=1.1, look=0.0),
        PolylineWalk(waypoints=((13.0, -9.75), (2.4, 3.2), (-13.0, 9.75)), height=2.5, look=0.0),
        PolylineWalk(waypoints=((13.0, 9.75), (-2.4, 3.2), (-13.0, -9.75)), height=2.5, look=90.0),
        PolylineWalk(waypoints=((-13.0, 9.75), (-2.4, -3.2), (13.0, -9.75)), height=1.1, look=-90.0),
    ),
    frames=336, turn=2.0, bob=0.025, step=0.75,
)

# Twelve more test walks like the courtyard's (``synthetic_scene/courtyard_many_walks``): its three test lanes
# (3, 9, 15 eighteenths, halfway between two training lanes) each walked four times, twice each way, with
# phases and start points of their own and heights inside the training range; 1400 frames, four times the
# test split's, spaced as its are. Three test walks let one walk's coverage move a calibration's share by
# more than the 0.05 asked of it; twelve measure it four times as often (the lanes are still three).
COURTYARD_MANY_TEST = LaneWalks(
    lanes=(3 / 18, 9 / 18, 15 / 18) * 4,
    heights=(1.66, 1.70, 1.73, 1.64, 1.75, 1.68, 1.62, 1.71, 1.67, 1.74, 1.65, 1.69),
    clockwise=(True,) * 3 + (False,) * 3 + (True,) * 3 + (False,) * 3,
    frames=1400,
)

ROOM = TrajectoryConfig(
    center=(0.0, 0.0), inner=(1.35, 1.0), outer=(2.1, 1.5), exponent=2.5,
    train_lanes=(0.0, 1 / 3, 2 / 3, 1.0), test_lanes=(1 / 6, 0.5, 5 / 6),
    train_heights=(1.50, 1.56, 1.52, 1.58), test_heights=(1.53, 1.545, 1.555),
    train_frames=1000, test_frames=350,
    wobble=0.015, wobble_cycles=2, yaw_amp=(12.0, 4.0), yaw_period=(5.0, 1.6), inward_bias=20.0,
    pitch_mean=-14.0, pitch_amp=7.0, pitch_period=3.5, roll_amp=2.5, roll_period=2.8, bob=0.01, step=0.6,
    return_walks=True,
)
