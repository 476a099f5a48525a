"""Interaction synthesis (notes §7): the captured interaction trajectory (θr, C) replayed against a new
scene, one linear complementarity problem per step.

The run is split as MuJoCo splits it: a per-run :class:`SynthesisModel` (the hand, the bodies, their
nearest-point queries and contact points, the driving trajectory and the options), which no step
changes, apart from a per-step :class:`SynthesisState`; :func:`step` takes a state to the next one
through five stage functions (notation: docs/notation.md):

1. :func:`start_configuration` (contacts): every hand proxy near a body mesh, every point of a
   dynamic body near a static one, and every point of a static body near a dynamic one; per contact
   the points, the outward normal d_i0 (of the side that is pushed back, B), the separation s_i0 and
   the friction cone D_i, E_i, F_i (§7.1.1).  Contact i pushes side A (the hand, a dynamic body
   resting on something, or a static body's point, which does not move) with f_i and side B with −f_i.
2. :func:`assemble` (eq. 10, generalised to any pair): the contacts' relative motion over the step

       Δu = (G − U_φ) f + J (θr(k+1) − θ(k)) + (T_Δ x − x) + sum_b ε_b h Γ Ad_b φ̄_b,

   G = J C Jᵀ the hand's compliance over the hand contacts (eq. 5), −U_φ = sum_b ε_b Γ Σ_b Γᵀ ε_b the
   bodies' mobility (§7.1.2; ε_b = ±1 on the rows where body b is side A/B), φ̄_b the bodies' free
   velocities.  Using θ(k) itself rather than θr(k) + C Jᵀ f(k) is eq. 10 with the drift θ_err of
   eq. 7 folded in, so it does not accumulate; T_Δ = T_root(k+1) T_root(k)⁻¹ is the captured root's
   own (kinematic) motion over the step, moving hand points x with it.  With f = D β this gives the
   LCP of §7.1.3, [[Dᵀ(G − U_φ)D, −Eᵀ], [F, 0]] (β, λ) + (s + Dᵀ q₀, 0) ⊥ (β, λ).  Each polyhedral
   cone is turned so that one edge lies along the contact's slip direction under exact (circular)
   Coulomb friction at the last step (:func:`coulomb_slip`): the polyhedral cone is exact for a
   contact that goes on sliding that way, and a sticking contact is unaffected.
3. :func:`solve_contact_lcp` (§7.1.3): Lemke's method on a working set of the contacts, warm-started
   from the previous step's basis (matched contact by contact); a failure is retried with a slight
   regularisation; if it still fails the previous forces are kept for the contacts that persist and
   the frame is flagged (:attr:`Outcome.KEPT_PREVIOUS_FORCES`), never silently zeroed.
4. :func:`integrate_step`: θ(k+1) = θr(k+1) + C(k+1) Jᵀ f(k+1) (eq. 7 without θ_err); every dynamic
   body takes its Euler step (eq. 3).
5. :func:`look_ahead` and :func:`solve_with_corrections`: the contacts where the step ended (which the
   next step starts from).  The step is linear in its contacts; if it ends deeper than a tolerance
   inside a surface (a contact it did not have, e.g. a finger springing free of one contact onto
   another surface, or the lag of a linearised normal on a curved surface), it is solved again with
   that surface's tangent plane, as seen from the step's start, added as a constraint: n·(x_A − c) >= 0
   with c and n from where the step ended (from the first penetrating point along the way when the
   step moved a proxy more than the margin).  If the corrections run out with the step still ending
   inside (a snap the linearisation at the step's start cannot follow), :func:`synthesize` solves the
   step again from where it ended, at the same θr and C: one more iteration of the quasi-static
   equilibrium, linearised there (only the last is output).

Beyond the notes (issue 16, 17.4; :mod:`solver.limits`): the hand's joint limits are unilateral rows
of each step's LCP beside the contacts ((L1): a limit is a contact in joint space, complementary to
its torque), started from the limits that held the last step and those θr passes, grown while the
solved step passes another; an optional response time τ_r makes each joint a first-order system
((D1), the step's θr and C replaced by the damped ones; τ_r = 0 is the quasi-static step bit for bit);
a first frame deeper than 5 mm inside a body is resolved by a ramp that lets the hand's contacts keep
an overlap falling linearly to 0 over ``depenetration_time``, no joint turning faster than
``depenetration_speed`` (the ramp waits for them), a step it cannot take held back and the hand kept
where it was, and a ramp held back for as long as it should have taken reported as stalled, with what
it left inside (:func:`_depenetrate`); a wedged step whose re-solves all end
inside keeps the shallowest of them.  An animated body (``Body.pose`` (T, 4, 4)) is kinematic: its
pose at the step's end is the target's, and its motion T_Δb x − x over the step enters q₀ on its
side of every contact, so it pushes, and drags through friction, whatever it touches.

Results are reported per frame of the trajectory (``substeps`` steps per frame).
"""

from __future__ import annotations

import enum
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from .compliance import InteractionTrajectory
from .contact import CoherentQuery, crease_points, friction_basis
from .errors import IcapError
from .escape import escape_groups, escape_joints, find_escape
from .kinematics import HandModel, Pose
from .lcp import LCPResult, lcp_residual, lemke
from .limits import (
    DEPENETRATION_SPEED,
    DEPENETRATION_TIME,
    RAMP_MIN_DEPTH,
    LimitId,
    allowed_overlap,
    clip_to_limits,
    damped_target,
    limit_rows,
    outside_limits,
)
from .rigid_body import Body, BodyState, free_velocity, integrate, mobility
from .spatial import adjoint, cross, gamma, invert_transform, transform_points

__all__ = [
    "Scene",
    "SynthesisResult",
    "synthesize",
    "SynthesisOptions",
    "SynthesisModel",
    "SynthesisState",
    "StepTarget",
    "StepReport",
    "Outcome",
    "ContactKind",
    "ContactId",
    "StageClock",
    "build_model",
    "initial_state",
    "step",
    "start_configuration",
    "assemble",
    "solve_contact_lcp",
    "integrate_step",
    "look_ahead",
    "solve_with_corrections",
    "contact_lcp_matrices",
    "working_set_lcp",
    "coulomb_slip",
]


@dataclass
class Scene:
    """bodies [Body]; friction μ for contacts whose body gives none; gravity (3,) m/s²."""

    bodies: list
    friction: float = 0.6
    gravity: tuple = (0.0, 0.0, -9.81)

    def __post_init__(self):
        self.bodies = list(self.bodies)
        for b in self.bodies:
            if not isinstance(b, Body):
                raise IcapError(f"Scene: {b!r} is not a solver.Body")
        if not self.friction >= 0:
            raise IcapError(f"Scene: friction {self.friction} must be >= 0")


@dataclass
class SynthesisResult:
    """Per frame: theta (T, n), body_poses (T, n_bodies, 4, 4) T_world_body, proxy_forces
    (T, n_proxies, 3) total contact force on each proxy (on the hand, world), contacts (list of T
    dicts of arrays, one row per contact: proxy (-1 for body–body), pushed (-1 the hand, else the
    body whose point it is), body (the body whose surface it is), point (on ``pushed``), normal (out
    of ``body``), force (world, on ``pushed``; ``body`` takes −force), separation), lcp_status
    (T,) the worst :class:`Outcome` label of the frame's steps, failed_frames, theta_err (T,) max
    |θ_err| of eq. 7 (rad, the linearisation's equilibrium error, θ − θr − C (Jᵀ f + U_Lᵀ τ) with the
    torques of the joint limits and speed bounds that held the step), penetration (T,) deepest
    penetration at the start of the frame's steps (m, true depth, not less the start-inside ramp's
    allowance), timings (s per stage), success (no failed frame), status, message, steps, pivots (LCP
    pivots over the run), corrections (steps solved again after the look-ahead found them
    penetrating: with a surface's plane added, or from where they ended), issues (list of str: the
    soft problems of the run, e.g. frames whose LCP failed, a start inside a surface), deviation (n,)
    the largest |θ − θr| of each joint over the run (rad), joint_step (T,) the largest |θ(k) − θ(k−1)|
    over the joints of each frame (rad; 0 at the first), start_overlap (m) the depth by which θr's
    first frame puts the hand inside a body, start_frames the frames the start-inside ramp took to
    resolve it (0 when it starts outside; T when it did not, then said in ``issues``).

    ``message`` reads: "<T> frames (<steps> steps), <n> failed frames[: list]; max penetration <p> mm
    after the start (<d> mm inside at the start, resolved over <N> frames, no joint faster than <ω>
    rad/s (<a>° a step)), max deviation <x>° (<joint>,
    the largest |θ − θr>), max joint step <y>°/frame (after the start), eq. 7 error <e>°, <c> corrected
    steps": p the largest ``penetration`` after the ramp's frames (and at the run's end), d and N as
    ``start_overlap`` and ``start_frames`` (the parenthesis only when it starts inside; "(<d> mm inside at
    the start, NOT resolved: <l> mm still inside at the end)" when the ramp could not push the hand out,
    with the proxies, frames and joints at their limits in ``issues``), ω ``depenetration_speed`` and
    a = ω h the most any joint turned in a step of the ramp, x the largest
    of ``deviation`` and its joint, y the largest ``joint_step`` after the ramp's frames (over the
    whole run when the ramp did not end: then "<y>°/frame (in the unresolved ramp)"), e the largest
    ``theta_err`` over the same frames less those the ramp held the hand in (no equilibrium is solved
    there; "not defined" when none is left)."""

    times: np.ndarray
    theta: np.ndarray
    body_poses: np.ndarray
    proxy_forces: np.ndarray
    contacts: list
    lcp_status: np.ndarray
    failed_frames: list
    theta_err: np.ndarray
    penetration: np.ndarray
    timings: dict = field(default_factory=dict)
    success: bool = True
    status: str = "ok"
    message: str = ""
    steps: int = 0
    pivots: int = 0
    corrections: int = 0
    issues: list = field(default_factory=list)
    deviation: np.ndarray = None
    joint_step: np.ndarray = None
    start_overlap: float = 0.0
    start_frames: int = 0


class Outcome(enum.IntEnum):
    """How a step's contact LCP was solved, from best to worst (a frame reports its worst step)."""

    SOLVED = 0
    REGULARISED = 1  # solved after adding 1e-9 max|M| I to M
    FRICTIONLESS = 2  # no solution with friction; solved with the hand's contacts frictionless
    KEPT_PREVIOUS_FORCES = 3  # no solution: the contacts that persist keep the last step's forces

    @property
    def label(self) -> str:
        """The status word of :attr:`SynthesisResult.lcp_status`: "solved", "regularised",
        "frictionless" or "kept previous forces"."""
        return self.name.lower().replace("_", " ")


class ContactKind(enum.Enum):
    """Which pair a contact joins (side A, whose point it is, against side B, whose surface it is)."""

    HAND = "hand"  # a hand proxy (A) on a body (B)
    BODY = "body"  # a dynamic body's point (A) on a static body's mesh (B)
    STATIC = "static"  # a static body's point (A) on a dynamic body's mesh (B)


class ContactId(NamedTuple):
    """The identity of a contact from step to step (warm starts, kept forces, slip directions).

    kind: :class:`ContactKind`; a: the proxy (HAND) or the body whose point it is; point: that body's
    point index (-1 for HAND); b: the body whose surface it is; plane: 0 for the contact itself, > 0
    for a second tangent plane the look-ahead added for it within one step (a concave corner)."""

    kind: ContactKind
    a: int
    point: int
    b: int
    plane: int = 0

    @property
    def base(self) -> ContactId:
        """The contact itself, without the look-ahead's plane number."""
        return self._replace(plane=0)


_STAGES = ("contacts", "assembly", "lcp", "cones", "integration")


class StageClock:
    """Wall-clock seconds per stage of the step (``seconds``: {stage: s}), exclusive of nested stages:
    ``with clock.stage("lcp"):`` inside ``with clock.stage("assembly"):`` counts its time only once."""

    def __init__(self):
        self.seconds = dict.fromkeys(_STAGES, 0.0)
        self._open = []  # [start time, time of nested stages] per open stage
        self._stages = {name: _Stage(self, name) for name in _STAGES}

    def stage(self, name: str) -> _Stage:
        """The context manager that times stage ``name`` (one of "contacts", "assembly", "lcp", "cones",
        "integration")."""
        return self._stages[name]


class _Stage:
    """``with`` one stage of a :class:`StageClock` (a plain class: cheaper per step than a generator)."""

    def __init__(self, clock, name):
        self.clock, self.name = clock, name

    def __enter__(self):
        self.clock._open.append([time.perf_counter(), 0.0])

    def __exit__(self, *exc):
        t0, inner = self.clock._open.pop()
        dt = time.perf_counter() - t0
        self.clock.seconds[self.name] += dt - inner
        if self.clock._open:
            self.clock._open[-1][1] += dt
        return False


@dataclass(frozen=True)
class SynthesisOptions:
    """The run's options (see :func:`synthesize`): friction_directions 2m, substeps per frame, margin
    (m), penetration_tolerance (m), max_corrections, align_cones, joint_limits (the hand's limits as
    LCP rows, :mod:`solver.limits`), response_time τ_r (s, joint damping (D1); 0: quasi-static),
    depenetration_time (s, the start-inside ramp), depenetration_speed (rad/s, the fastest a joint may
    turn while the ramp resolves a start inside), lcp_solver (the LCP solver of every step, with
    :func:`solver.lemke`'s signature and result)."""

    friction_directions: int = 8
    substeps: int = 1
    margin: float = 0.002
    penetration_tolerance: float = 5e-5
    max_corrections: int = 4
    align_cones: bool = True
    joint_limits: bool = True
    response_time: float = 0.0
    depenetration_time: float = DEPENETRATION_TIME
    lcp_solver: Callable = lemke
    depenetration_speed: float = DEPENETRATION_SPEED

    def check(self):
        """IcapError naming the option that is out of range."""
        if self.substeps < 1 or int(self.substeps) != self.substeps:
            raise IcapError(f"synthesize: substeps must be a positive integer, got {self.substeps}")
        if (
            not self.penetration_tolerance >= 0
            or self.max_corrections < 0
            or int(self.max_corrections) != self.max_corrections
        ):
            raise IcapError(
                f"synthesize: penetration_tolerance must be >= 0 and max_corrections a non-negative "
                f"integer, got {self.penetration_tolerance} and {self.max_corrections}"
            )
        if not (self.response_time >= 0 and self.depenetration_time >= 0):
            raise IcapError(
                f"synthesize: response_time and depenetration_time must be >= 0 s, got {self.response_time} "
                f"and {self.depenetration_time}"
            )
        if not self.depenetration_speed > 0:
            raise IcapError(f"synthesize: depenetration_speed must be > 0 rad/s, got {self.depenetration_speed}")


@dataclass(frozen=True)
class SynthesisModel:
    """What a run keeps from step to step and no step changes: the hand (HandModel), the scene's
    bodies (masses overridden), ``dynamic`` (their indices), the nearest-point queries (``hand_queries``
    [b] for the hand on body b, ``body_queries`` [(a, b)] for moving body a on static body b; each a
    :class:`CoherentQuery`, whose cache of far points is its only memory), the bodies' contact points
    (:func:`_contact_points`), μ and gravity of the scene, the step h (s), the driving trajectory
    theta_r (T, n), compliance C (T, n) scaled, root (T, 4, 4) T_world_root, the options, the
    run's :class:`StageClock` and the depth d₀ (m) by which the first frame puts the hand inside a body
    (the start-inside ramp's, :mod:`solver.limits`; 0 when within RAMP_MIN_DEPTH)."""

    hand: HandModel
    bodies: tuple
    dynamic: tuple
    hand_queries: tuple
    body_queries: dict
    points: dict
    friction: float
    gravity: tuple
    h: float
    theta_r: np.ndarray
    compliance: np.ndarray
    root: np.ndarray
    options: SynthesisOptions
    clock: StageClock
    start_overlap: float = 0.0


@dataclass(slots=True)
class StepTarget:
    """What a step drives towards: θr(k+1) (n,), C(k+1) (n,) (both after the joint damping (D1) of
    :mod:`solver.limits`), T_world_root(k+1) (4, 4), the output frame it belongs to (where its drift
    θ_err is recorded), the overlap (m) the start-inside ramp still allows every hand contact at the
    step's end (:func:`_hand_allowance`), the poses T_world_body (4, 4) at the
    step's end of the animated (kinematic) bodies {b: pose}, and whether the hand's contacts have
    friction in the step (False in the steps of the start-inside ramp: :func:`_step_friction`),
    whether the step belongs to that ramp (:func:`_ramping`, from the state it starts from), and the
    proxies whose contacts an escape sets aside (:func:`_escape_step`)."""

    theta_r: np.ndarray
    compliance: np.ndarray
    root: np.ndarray
    frame: int
    overlap: float = 0.0
    kinematic: dict = field(default_factory=dict)
    hand_friction: bool = True
    ramping: bool = False
    ghost: tuple = ()


@dataclass(slots=True)
class StepReport:
    """What one step did: its :class:`Outcome`, LCP pivots, corrections (re-solves with added planes),
    the deepest penetration at its start (m), whether it still ends deeper than the tolerance inside a
    surface, and the drift (frame, max |θ_err| rad) of the step before it, measured at this step's
    start (None when that step had no hand contact)."""

    outcome: Outcome
    pivots: int
    corrections: int
    start_penetration: float
    ends_inside: bool
    drift: tuple | None


@dataclass(slots=True)
class _Ahead:
    """Where a step ended, the next step's start: the hand's pose, its root T_world_root, the bodies'
    poses T_world_body and the contacts found there."""

    pose: Pose
    root: np.ndarray
    body_poses: list
    contacts: _Contacts


@dataclass(slots=True)
class _DriftProbe:
    """What the drift θ_err of eq. 7 of a step needs, measured where the step ended: its hand contacts'
    links (H,) and points (H, 3) world, its start frames T_world_link (n, 4, 4), forces (H, 3), C and
    θr (n,) it drove towards, the output frame it belongs to, and the torque U_Lᵀ τ (n,) of the joint
    limits and speed bounds that held it (part of the equilibrium, not of the error)."""

    links: np.ndarray
    points: np.ndarray
    frames: np.ndarray
    forces: np.ndarray
    compliance: np.ndarray
    theta_r: np.ndarray
    frame: int
    limit_torque: np.ndarray | float = 0.0


@dataclass(frozen=True)
class SynthesisState:
    """The state between two steps: θ (n,), the bodies' :class:`BodyState` list, the last step's
    contacts (:class:`_Contacts`) and forces (K, 3), its LCP's (contact ids, basis) for warm starts,
    the limits (LimitId) that held the hand in it,
    the Coulomb slip direction of each contact that slid ({ContactId: (3,)}), what its drift needs,
    where it ended (its contacts there are the next step's), the next step's :class:`StepTarget`, the
    last step's :class:`StepReport`, and the start-inside ramp's clock (s of its schedule done) and
    held steps (in a row: steps it could not advance; :func:`_depenetrate`), and whether the joint
    speed bound held a joint in its last step."""

    theta: np.ndarray
    bodies: list
    contacts: _Contacts
    forces: np.ndarray
    last_lcp: tuple | None = None
    limits: tuple = ()
    slip: dict = field(default_factory=dict)
    drift: _DriftProbe | None = None
    ahead: _Ahead | None = None
    target: StepTarget | None = None
    report: StepReport | None = None
    ramp_clock: float = 0.0
    ramp_holds: int = 0
    ramp_bound: bool = False
    escapes: tuple = ()  # the escapes under way (:class:`solver.escape.Escape`)
    searched: tuple = ()  # ((proxies, Escape or None), ...): the last escape search (:func:`_escape_step`)
    searches: int = 0  # escape searches so far
    escaped: tuple = ()  # every escape started so far


@dataclass
class _Contacts:
    """The contact set of one step (K contacts): ids (K ContactId), proxy and link (-1 for body–body),
    side A (-1 the hand, else a body index), side B (a body index)."""

    ids: list
    proxy: np.ndarray
    link: np.ndarray
    side_a: np.ndarray
    side_b: np.ndarray
    point: np.ndarray  # (K, 3) world: the A-side material point (hand surface / body point)
    normal: np.ndarray  # (K, 3) world, out of B towards A
    separation: np.ndarray  # (K,)
    mu: np.ndarray  # (K,)

    @classmethod
    def concat(cls, parts):
        """One contact set from parts: dicts of the fields above (ids a list, the rest arrays or
        scalars per contact, in the same order)."""
        if not parts:
            return cls([], *(np.zeros((0, 3) if f in ("point", "normal") else (0,), dtype=t) for f, t in _FIELDS))
        return cls(
            [k for p in parts for k in p["ids"]],
            *(
                np.concatenate(
                    [np.asarray(p[f], dtype=t).reshape((-1, 3) if f in ("point", "normal") else -1) for p in parts]
                )
                for f, t in _FIELDS
            ),
        )


_FIELDS = (
    ("proxy", int),
    ("link", int),
    ("side_a", int),
    ("side_b", int),
    ("point", float),
    ("normal", float),
    ("separation", float),
    ("mu", float),
)


def _rows(ids, *, side_a, side_b, point, normal, separation, mu, proxy=None, link=None):
    """The fields of :class:`_Contacts` for K contacts of one kind: ids (K,), side A (-1 the hand) and
    side B, points, normals (world) and separations; proxy and link -1 where not given."""
    nc = len(ids)
    return dict(
        ids=ids,
        proxy=np.full(nc, -1) if proxy is None else proxy,
        link=np.full(nc, -1) if link is None else link,
        side_a=np.full(nc, side_a),
        side_b=np.full(nc, side_b),
        point=point,
        normal=normal,
        separation=separation,
        mu=np.full(nc, mu),
    )


def _hand_contacts(model, frames, poses):
    """The hand proxies within the margin of each body: link frames (n, 4, 4), body poses T_world_body.
    A run that starts inside a body looks d₀ deeper too, so that the proxies the start-inside ramp lets
    be inside are seen."""
    hand, margin = model.hand, model.options.margin
    centers = transform_points(frames[hand.proxy_links], hand.proxy_centers)  # (P, 3)
    radii = hand.proxy_radii
    for b, (body, T_wb) in enumerate(zip(model.bodies, poses)):
        local = transform_points(invert_transform(T_wb), centers)
        c, n, d = model.hand_queries[b].nearest(local, radii + margin + model.start_overlap)
        sep = d - radii
        hit = np.flatnonzero(np.isfinite(d) & (sep < margin))
        if not len(hit):
            continue
        n_w = n[hit] @ T_wb[:3, :3].T
        yield _rows(
            [ContactId(ContactKind.HAND, int(p), -1, b) for p in hit],
            side_a=-1,
            side_b=b,
            point=centers[hit] - radii[hit, None] * n_w,
            normal=n_w,
            separation=sep[hit],
            mu=model.friction if body.friction is None else body.friction,
            proxy=hit,
            link=hand.proxy_links[hit],
        )


def _pair_friction(model, body_a, body_b):
    """μ of two bodies' contact: the smaller of theirs, the scene's if neither gives one."""
    mus = [x for x in (body_a.friction, body_b.friction) if x is not None]
    return min(mus) if mus else model.friction


def _body_contacts(model, poses):
    """Contacts of every dynamic body a with every static body b, found from both sides: a's points
    against b's mesh (A = a), and b's points within a's bounding sphere against a's mesh (A = b, the
    static side, so that the contact's normal is out of a's surface).  A body's points
    (:func:`_contact_points`) are its vertices and points along its creases, so that an edge crossing
    an edge is held apart at one of them."""
    margin, bodies, points = model.options.margin, model.bodies, model.points
    for a in model.dynamic:
        body_a, T_a = bodies[a], poses[a]
        local_a, extent = points[a]
        verts = transform_points(T_a, local_a)
        for b, (body_b, T_b) in enumerate(zip(bodies, poses)):
            if b == a or body_b.dynamic:
                continue
            mu = _pair_friction(model, body_a, body_b)
            c, n, d = model.body_queries[(a, b)].nearest(transform_points(invert_transform(T_b), verts), margin)
            hit = np.flatnonzero(np.isfinite(d) & (d < margin))
            if len(hit):
                yield _rows(
                    [ContactId(ContactKind.BODY, a, int(v), b) for v in hit],
                    side_a=a,
                    side_b=b,
                    point=verts[hit],
                    normal=n[hit] @ T_b[:3, :3].T,
                    separation=d[hit],
                    mu=mu,
                )
            fixed = points[b]
            centre = transform_points(invert_transform(T_b), T_a[:3, 3]) if body_b.animated else T_a[:3, 3]
            near = np.asarray(fixed.query_ball_point(centre, extent + margin), dtype=np.int64)
            if not len(near):
                continue
            world = transform_points(T_b, fixed.data[near]) if body_b.animated else fixed.data[near]
            c, n, d = body_a.query.nearest(transform_points(invert_transform(T_a), world), margin)
            hit = np.flatnonzero(np.isfinite(d) & (d < margin))
            if len(hit):
                yield _rows(
                    [ContactId(ContactKind.STATIC, b, int(v), a) for v in near[hit]],
                    side_a=b,
                    side_b=a,
                    point=world[hit],
                    normal=n[hit] @ T_a[:3, :3].T,
                    separation=d[hit],
                    mu=mu,
                )


def _contact_points(bodies, spacing):
    """Per body, the points at which it touches other bodies: its vertices and points every ``spacing``
    along its creases (:func:`crease_points`); for a moving body in its own frame, with their largest
    distance from its origin ((P, 3), reach), for a static one as a k-d tree in the world (in its own
    frame for an animated one)."""
    out = {}
    for b, body in enumerate(bodies):
        pts = np.concatenate([body.vertices, crease_points(body.vertices, body.faces, spacing)])
        out[b] = (
            (pts, float(np.linalg.norm(body.vertices, axis=1).max()))
            if body.dynamic
            else cKDTree(pts if body.animated else transform_points(body.pose, pts))
        )
    return out


def _find_contacts(model, frames, poses):
    """The contact set (:class:`_Contacts`) of the hand with link frames ``frames`` (n, 4, 4) and the
    bodies at poses T_world_body: the hand's contacts first, then the bodies'."""
    return _Contacts.concat([*_hand_contacts(model, frames, poses), *_body_contacts(model, poses)])


@dataclass
class _Mobility:
    """The contacts' relative motion over a step as a function of their forces, in factored form:
    Δu = U Σ Uᵀ f + q₀ (eq. 10 with the bodies' −U_φ), f and Δu (3K,) stacked per contact (K contacts).

    U (3K, r), Σ (r, r) symmetric positive semi-definite: the first n columns of U are the hand's
    point Jacobians J on the hand contacts' rows with Σ = diag(C) there, so that U Σ Uᵀ holds
    G = J C Jᵀ (eq. 5); then six columns per dynamic body b, ε_b Γ (ε_b = +1 on rows where b is side
    A, −1 where it is side B), with Σ_b = h² Ad M⁻¹ Adᵀ (:func:`mobility`), so that U Σ Uᵀ = G − U_φ.  Uᵀ f is then the
    generalised force of the contacts on every mobile thing: Jᵀ f on the hand's joints, the world
    wrench sum ε_b Γᵀ f on each body."""

    U: np.ndarray
    Sigma: np.ndarray
    q0: np.ndarray

    def motion(self, f):
        """Δu (K, 3) for forces f (K, 3) on side A."""
        return (self.U @ (self.Sigma @ (self.U.T @ f.reshape(-1))) + self.q0).reshape(-1, 3)

    def blocks(self, i):
        """Contacts i's own 3 x 3 blocks of U Σ Uᵀ: (L,) -> (L, 3, 3)."""
        Ui = self.U.reshape(-1, 3, self.U.shape[1])[i]
        return Ui @ self.Sigma @ Ui.transpose(0, 2, 1)


def _contact_mobility(cs, pose, th_r, C, root_motion, movers, h, motions=None):
    """The :class:`_Mobility` of the contacts ``cs`` at ``pose``: q₀ = J (θr(k+1) − θ(k)) + (T_Δ x − x)
    on the hand rows (root_motion T_Δ (4, 4) or None) plus sum_b ε_b h Γ Ad_b φ̄_b; movers lists the
    dynamic bodies as (index, Body, BodyState, φ̄ (6,)), which gives the order of U's column blocks.
    motions {b: T_Δb (4, 4)}: the animated (kinematic) bodies' own motion over the step, which moves
    their side of a contact by T_Δb x − x (+ where b is side A, − where it is side B): a moving surface
    pushes, and its tangential motion enters the friction cone's rows, so it drags."""
    nc, n = len(cs.ids), len(C)
    hand = np.flatnonzero(cs.side_a < 0)
    r = n + 6 * len(movers)
    U = np.zeros((nc, 3, r))
    Sigma = np.zeros((r, r))
    Sigma[np.arange(n), np.arange(n)] = C
    q0 = np.zeros((nc, 3))
    if len(hand):
        J = pose.jacobians(cs.link[hand], cs.point[hand])  # (H, 3, n)
        U[hand, :, :n] = J
        q0[hand] = J @ (th_r - pose.theta)
        if root_motion is not None:  # the root's own motion
            q0[hand] += transform_points(root_motion, cs.point[hand]) - cs.point[hand]
    if movers and nc:
        Gam = gamma(cs.point)  # (K, 3, 6)
        for j, (b, body, state, phibar) in enumerate(movers):
            eps_b = (cs.side_a == b).astype(float) - (cs.side_b == b)
            cols = slice(n + 6 * j, n + 6 * j + 6)
            U[:, :, cols] = Gam * eps_b[:, None, None]
            Sigma[cols, cols] = mobility(body, state, h)  # −U_φ
            q0 += h * U[:, :, cols] @ (adjoint(state.T_world_com) @ phibar)  # ε_b h Γ Ad φ̄
    for b, T_d in (motions or {}).items():
        eps_b = (cs.side_a == b).astype(float) - (cs.side_b == b)
        rows = np.flatnonzero(eps_b)
        if len(rows):
            q0[rows] += eps_b[rows, None] * (transform_points(T_d, cs.point[rows]) - cs.point[rows])
    return _Mobility(U.reshape(3 * nc, r), Sigma, q0.reshape(-1))


def contact_lcp_matrices(DU, Sigma, q_cone, mu, AL=None, qL=None):
    """The LCP of §7.1.3 for K contacts, unknowns (β_1 … β_K, λ_1 … λ_K): with DU (K, c, r) = D_iᵀ U_i
    (the mobility factor seen along each cone's c directions), Σ (r, r), q_cone (K, c) = s_i0 e_0 +
    D_iᵀ q₀_i and μ (K,), M = [[(DU) Σ (DU)ᵀ, −Eᵀ], [F, 0]] (the first block is Dᵀ(G − U_φ)D) and
    q = (q_cone, 0).  With L joint-limit rows (:mod:`solver.limits`, (L1)) AL (L, r) and qL (L,), the
    unknowns end with the limits' torques τ (L,) and M gains the rows and columns [A Σ A_Lᵀ; 0] and
    [A_L Σ Aᵀ, 0, A_L Σ A_Lᵀ], q the entries qL."""
    nc, c, r = DU.shape
    A = DU.reshape(nc * c, r)
    M = _lcp_pattern(nc, c).copy()
    M[: c * nc, : c * nc] = A @ Sigma @ A.T
    M[c * nc + np.arange(nc), c * np.arange(nc)] = mu  # F_i = (μ_i, −1, …, −1)
    q = np.zeros(c * nc + nc)
    q[: c * nc] = q_cone.reshape(-1)
    if AL is None or not len(AL):
        return M, q
    m0, L = len(q), len(AL)
    SA = Sigma @ AL.T  # (r, L)
    out = np.zeros((m0 + L, m0 + L))
    out[:m0, :m0] = M
    out[: c * nc, m0:] = A @ SA
    out[m0:, : c * nc] = out[: c * nc, m0:].T
    out[m0:, m0:] = AL @ SA
    return out, np.concatenate([q, qL])


def _closing(cs, free_gap):
    """The contacts that would close with no force (free gap s_i0 + n_iᵀ q₀_i < 0) that start the
    working set: all of the hand's; of two bodies', only the deepest and the four that span the
    patch in its plane (a resting face has many coplanar vertices, but a rigid body needs few of them
    to stand on; the working set's growth adds any others that would still close).  (K,) bool."""
    start = free_gap < 0
    bodies = start & (cs.side_a >= 0)
    if not bodies.any():
        return start
    start &= cs.side_a < 0
    pairs = cs.side_a * (cs.side_b.max() + 1) + cs.side_b
    for pair in np.unique(pairs[bodies]).tolist():
        i = np.flatnonzero(bodies & (pairs == pair))
        n = cs.normal[i].mean(axis=0)
        u = np.cross(n, (1.0, 0.0, 0.0) if abs(n[0]) < 0.9 else (0.0, 1.0, 0.0))
        plane = cs.point[i] @ np.stack([u, np.cross(n, u)], axis=1)  # (m, 2)
        start[i[[*plane.argmin(axis=0), *plane.argmax(axis=0), free_gap[i].argmin()]]] = True
    return start


@functools.lru_cache(maxsize=64)
def _lcp_pattern(nc, c):
    """The fixed entries of the LCP matrix for nc contacts of c cone directions (read-only): −Eᵀ with
    E_i = (0, −1, …, −1), and the −1s of F_i = (μ_i, −1, …, −1)."""
    i = np.arange(nc)
    M = np.zeros((c * nc + nc, c * nc + nc))
    tangents = c * i[:, None] + np.arange(1, c)  # columns of the 2m tangents of contact i
    M[tangents, c * nc + i[:, None]] = 1.0
    M[c * nc + i[:, None], tangents] = -1.0
    M.setflags(write=False)
    return M


def working_set_lcp(DU, Sigma, q_cone, mu, work, solve, AL=None, qL=None):
    """The LCP of :func:`contact_lcp_matrices` over all K contacts, solved on a working set of them.

    The contacts outside the set get β_i = 0; with β_i = 0, w_λi = 0, and λ_i = max(0, −min_j w_βij)
    over the tangent rows (which have +λ_i in them) makes every w_βij >= 0 there.  So a solution on the
    set, extended that way, solves the whole LCP exactly when every contact outside keeps its normal
    row w_βi0 = s_i0 + n_iᵀ Δu_i >= 0 under the forces found; any that would not joins the set and it
    is solved again.  The whole w is A Σ A_Sᵀ β_S + q_cone with A = DU: no whole M is formed.

    DU (K, c, r), Σ (r, r), q_cone (K, c), μ (K,) as for :func:`contact_lcp_matrices`; work (K,) bool the
    starting set; solve(ws, M, q) -> an LCPResult for the set's LCP, or None when it failed; AL (L, r)
    and qL (L,): joint-limit rows, always in the set (:func:`contact_lcp_matrices`).
    Returns (ws, result, z): ws the working set's contact indices, z (c nc + nc + L,) the whole LCP's
    (β, λ, τ); or (ws, None, None)."""
    nc, c, r = DU.shape
    tol = 1e-8 * (1.0 + np.abs(q_cone).max(initial=0.0))
    work = np.array(work, dtype=bool)
    n_lim = 0 if AL is None else len(AL)
    while True:
        ws = np.flatnonzero(work)
        res = solve(ws, *contact_lcp_matrices(DU[ws], Sigma, q_cone[ws], mu[ws], AL, qL))
        if res is None:
            return ws, None, None
        beta = np.zeros((nc, c))
        lam = np.zeros(nc)
        m = c * len(ws)
        beta[ws] = res.z[:m].reshape(-1, c)
        lam[ws] = res.z[m : m + len(ws)]
        tau = res.z[m + len(ws) :]
        gen = beta[ws].reshape(-1) @ DU[ws].reshape(-1, r)  # Aᵀ β: (r,)
        if n_lim:
            gen = gen + tau @ AL
        w = DU @ (Sigma @ gen) + q_cone  # (nc, c)
        closing = ~work & (w[:, 0] < -tol)
        if not closing.any():
            out = ~work
            lam[out] = np.maximum(0.0, -w[out, 1:].min(axis=1, initial=np.inf))
            return ws, res, np.concatenate([beta.reshape(-1), lam, tau])
        work |= closing


def _warm_start(last, keys, c):
    """The basis of an earlier solve, ``last`` = (its contacts' keys, LCPResult.basis), as the warm
    start of an LCP over the contacts ``keys`` (c + 1 unknowns each) and the joint limits among them
    (:class:`LimitId`, last, one unknown each): contact by contact and limit by limit for those that
    persist, w basic for the new ones (None without an earlier solve)."""
    if last is None:
        return None
    old_keys, basis = last
    if old_keys == keys:
        return basis
    nc = sum(not isinstance(k, LimitId) for k in keys)
    nc_old = sum(not isinstance(k, LimitId) for k in old_keys)
    warm = np.zeros(c * nc + nc + len(keys) - nc, bool)
    where = {key: j for j, key in enumerate(old_keys)}
    for i, key in enumerate(keys):
        j = where.get(key)
        if j is None:
            continue
        if i >= nc:  # a limit: its one unknown after the contacts'
            warm[c * nc + i] = basis[c * nc_old + j]
        else:
            warm[c * i : c * i + c], warm[c * nc + i] = basis[c * j : c * j + c], basis[c * nc_old + j]
    return warm


def coulomb_slip(G_own, du, f, tangent, mu_fn):
    """The slip direction that exact (circular) Coulomb friction would give each sliding contact, for
    its normal force and the other contacts' forces as solved: with A = μ f_n (G_own)_tt (the contact's own
    tangential compliance block, 2 x 2 in a tangent basis) and b the rest of its tangential motion,
    friction −μ f_n ŝ opposes the slip s = b − A ŝ only if b = (A + ρ I) ŝ with ρ = |s|: ρ is the
    root of ‖(A + ρ I)⁻¹ b‖ = 1 (decreasing in ρ; Newton on the reciprocal, as for trust regions).

    For L sliding contacts: G_own (L, 3, 3) each one's own 3 x 3 block of the compliance G − U_φ, du (L, 3)
    the solved step's relative motions, f (L, 3) forces, tangent (L, 3, 2) orthonormal tangent pairs,
    mu_fn (L,) μ f_n -> (L, 3) unit slip directions (NaN where b does not reach past the cone: no slip
    needed)."""
    Tt = tangent.transpose(0, 2, 1)  # (L, 2, 3)
    with np.errstate(invalid="ignore", divide="ignore"):  # ρ = 0 rows give NaN: set below
        G_tt = Tt @ G_own @ tangent  # (L, 2, 2)
        ft = tangent @ (Tt @ f[:, :, None])  # own friction, (L, 3, 1)
        b = (Tt @ (du[:, :, None] - G_own @ ft))[:, :, 0]  # motion without it
        lam, Q = np.linalg.eigh(mu_fn[:, None, None] * G_tt)  # A = Q diag(λ) Qᵀ
        lam = np.maximum(lam, 0.0)  # PSD, up to round-off
        c = (b[:, None, :] @ Q)[:, 0]  # Qᵀ b
        # The root lies in [|b| − λ_max, |b| − λ_min]; from its left end, Newton on 1/φ (nearly linear
        # in ρ) rises to it monotonically, all contacts at once.  A root at ρ <= 0 means the contact
        # need not slip at all; so does b = 0 (no tangential motion), left at ρ = 0.
        bn = np.sqrt(b[:, 0] ** 2 + b[:, 1] ** 2)
        floor = 1e-12 * bn
        rho = np.maximum(bn - lam[:, 1], floor)
        live = bn > 0
        c2 = c * c
        for _ in range(30):
            d = lam + rho[:, None]
            r2 = c2 / (d * d)
            phi = np.sqrt(r2[:, 0] + r2[:, 1])
            dphi = -(r2[:, 0] / d[:, 0] + r2[:, 1] / d[:, 1]) / phi
            step = np.where(live, (1.0 / phi - 1.0) * phi * phi / dphi, 0.0)
            rho = np.where(live, np.maximum(rho + step, floor), rho)
            live &= (np.abs(step) > 1e-7 * rho) & (rho > floor)  # converged, or no slip (ρ <= 0)
            if not live.any():
                break
        rho[~(bn > 0)] = 0.0
        out = (tangent @ (Q @ (c / (lam + rho[:, None]))[:, :, None]))[:, :, 0]
        out[~(rho > 1e-9 * bn)] = np.nan
        return out / np.linalg.norm(out, axis=1, keepdims=True)


# ---------------------------------------------------------------- stage 1: the step's start


@dataclass(slots=True)
class _Start:
    """A step's start: the hand's pose, the bodies' poses T_world_body, the contacts there, and the
    captured root's own motion over the step T_Δ = T_root(k+1) T_root(k)⁻¹ (4, 4), None if it stays,
    and the animated bodies' own motions T_Δb = T_b(k+1) T_b(k)⁻¹."""

    pose: Pose
    body_poses: list
    contacts: _Contacts
    root_motion: np.ndarray | None
    motions: dict = None  # {b: T_Δb (4, 4)} of the animated bodies over the step


def _measure_drift(pose: Pose, probe: _DriftProbe) -> float:
    """max |θ_err| (rad) of eq. 7 for the step ``probe`` describes, at the configuration it reached:
    θ_err = θ − θr − C (Jᵀ f + U_Lᵀ τ) with J at the contact points moved with their links."""
    moved = transform_points(pose.frames[probe.links] @ invert_transform(probe.frames[probe.links]), probe.points)
    torque = pose.joint_torques(probe.links, moved, probe.forces) + probe.limit_torque
    err = pose.theta - probe.theta_r - probe.compliance * torque
    return float(np.abs(err).max())


def start_configuration(model: SynthesisModel, state: SynthesisState) -> tuple[_Start, tuple | None]:
    """Stage 1 (contacts, §7.1.1): where the step starts (the last step's end and its contacts, which
    its look-ahead found, or, for the first step, θ and the bodies' initial poses with a fresh contact
    search), and the drift (frame, max |θ_err|) of the last step measured there."""
    with model.clock.stage("contacts"):
        root = state.target.root
        if state.ahead is not None:
            a = state.ahead
            pose, root_start, poses, cs = a.pose, a.root, a.body_poses, a.contacts
        else:
            poses = _body_poses(model, state.bodies, state.target)
            pose = Pose(model.hand, state.theta, root)
            cs = _find_contacts(model, pose.frames, poses)
            root_start = root
        root_motion = None if np.array_equal(root_start, root) else root @ invert_transform(root_start)
        motions = {b: T @ invert_transform(poses[b]) for b, T in state.target.kinematic.items()}
        motions = {b: T for b, T in motions.items() if not np.array_equal(T, np.eye(4))}
        drift = None if state.drift is None else (state.drift.frame, _measure_drift(pose, state.drift))
    return _Start(pose, poses, cs, root_motion, motions), drift


def _body_poses(model: SynthesisModel, states: list, target: StepTarget) -> list:
    """T_world_body (4, 4) of every body: the dynamic and static ones from their states, the animated
    ones where the target puts them (the step's end)."""
    poses = [st.pose(b) for st, b in zip(states, model.bodies)]
    for b, T in target.kinematic.items():
        poses[b] = T
    return poses


# ---------------------------------------------------------------- stage 2: eq. 10 and the LCP's data


@dataclass(slots=True)
class _ConeLCP:
    """The LCP data of §7.1.3 for K contacts with c = 2m + 1 cone directions: D (K, 3, c) the cones,
    DU (K, c, r) = D_iᵀ U_i, q_cone (K, c) = s_i0 e_0 + D_iᵀ q₀_i, and the working set to start from
    (K,) bool."""

    D: np.ndarray
    DU: np.ndarray
    q_cone: np.ndarray
    work: np.ndarray


@dataclass
class _Memory:
    """What the attempts of one step pass on to each other and to the next step: the last solved LCP
    (contact ids, basis) and the contacts' Coulomb slip directions {ContactId: (3,)}.  A copy of the
    state's, so that a step does not change the state it was given."""

    last_lcp: tuple | None
    slip: dict


def assemble(
    model: SynthesisModel,
    state: SynthesisState,
    memory: _Memory,
    cs: _Contacts,
    pose: Pose,
    phibar: dict,
    root_motion,
    motions: dict | None = None,
) -> tuple[_Mobility, _ConeLCP | None]:
    """Stage 2 (eq. 10, §7.1.3): the contacts' mobility Δu = U Σ Uᵀ f + q₀ (:func:`_contact_mobility`)
    and, with contacts, the cones D_i (turned along the last slip), DU, q_cone and the starting working
    set: the contacts that would close with no force (:func:`_closing`) and those that carried force in
    the last step.  phibar {b: φ̄ (6,)}; root_motion T_Δ (4, 4) or None; motions {b: T_Δb} of the
    animated bodies.  The hand rows' gaps are offset by the overlap the start-inside ramp still allows
    at the step's end (``target.overlap``, :mod:`solver.limits`)."""
    t, opts = state.target, model.options
    with model.clock.stage("assembly"):
        movers = [(b, model.bodies[b], state.bodies[b], phibar[b]) for b in model.dynamic]
        mob = _contact_mobility(cs, pose, t.theta_r, t.compliance, root_motion, movers, model.h, motions)
        nc = len(cs.ids)
        if not nc:
            return mob, None
        ref = (
            np.array([memory.slip.get(key, (1.0, 0.0, 0.0)) for key in cs.ids]) if opts.align_cones else (1.0, 0.0, 0.0)
        )
        D = friction_basis(cs.normal, opts.friction_directions, reference=ref)  # (K, 3, c)
        DU = D.transpose(0, 2, 1) @ mob.U.reshape(nc, 3, -1)  # D_iᵀ U_i (K, c, r)
        q_cone = np.einsum("kac,ka->kc", D, mob.q0.reshape(nc, 3))
        q_cone[:, 0] += cs.separation  # column 0: the free gap s_i0 + n_iᵀ q₀_i
        q_cone[:, 0] += _allowance(cs, t)
        pressed = {key for key, on in zip(state.contacts.ids, state.forces.any(axis=1).tolist()) if on}
        work = _closing(cs, q_cone[:, 0]) | np.array([key in pressed for key in cs.ids], dtype=bool)
    return mob, _ConeLCP(D, DU, q_cone, work)


# ---------------------------------------------------------------- stage 3: the working-set LCP

_STEP_BUDGET = dict(covering_tries=1, restarts=0, classify_rays=False)  # a failing step must stay cheap


class _StepLCP:
    """The ``solve`` of :func:`working_set_lcp` for one step's contacts: each working set's LCP by
    Lemke's method warm-started from the solve before (the last step's at first), a failure retried
    with M + 1e-9 max|M| I; records every result (``tried``), the solved (ids, basis) (``solves``),
    the pivots (``nit``) and the :class:`Outcome`."""

    def __init__(self, ids: list, last_lcp, c: int, clock: StageClock, limits: list = (), solve=lemke, before=None):
        self.ids, self.c, self.clock, self.limits, self.solve = ids, c, clock, list(limits), solve
        self.solves = [last_lcp]
        self.tried = list(before.tried) if before else []  # ``before``: a failed solve of the same step
        self.nit = before.nit if before else 0
        self.outcome = Outcome.SOLVED

    def __call__(self, ws, M, q):
        with self.clock.stage("lcp"):
            ids = [self.ids[i] for i in ws] + self.limits
            res = self.solve(M, q, warm_start=_warm_start(self.solves[-1], ids, self.c), **_STEP_BUDGET)
            if not res.success:
                res = self._regularised(M, q, res)
            self.nit += res.nit
            self.tried.append(res)
            if self.outcome is Outcome.KEPT_PREVIOUS_FORCES:
                return None
            self.solves.append((ids, res.basis))
            return res

    def _regularised(self, M, q, failed: LCPResult) -> LCPResult:
        eps = 1e-9 * max(1.0, np.abs(M).max())
        reg = self.solve(M + eps * np.eye(len(q)), q, **dict(_STEP_BUDGET, covering_tries=4))
        res = replace(reg, nit=failed.nit + reg.nit)
        ok = res.success and lcp_residual(M, q, res.z) <= 1e-6 * (1 + np.abs(q).max())
        self.outcome = Outcome.REGULARISED if ok else Outcome.KEPT_PREVIOUS_FORCES
        return res


def _step_friction(cs: _Contacts, target: StepTarget) -> np.ndarray:
    """(K,) μ of each contact of ``cs`` in the step towards ``target``: the contact's own, but 0 on the
    hand's contacts in a step of the start-inside ramp (``target.hand_friction`` False).  The overlap
    the ramp resolves is the scene's placement, not a contact the capture had, and friction on the
    faces the hand is pushed out through wedges it: the step's LCP with friction then has no solution
    although a way out within the joint limits exists (a box held in the sample's fist, its start 2 cm
    inside: Lemke ends on a ray step after step, while the frictionless LCP of the same step is solved),
    and the ramp stalls with the hand still inside."""
    if target.hand_friction:
        return cs.mu
    return _hand_frictionless(cs, cs.mu)


def _hand_frictionless(cs: _Contacts, mu: np.ndarray) -> np.ndarray:
    """(K,) μ with the hand's contacts of ``cs`` frictionless (0), the bodies' as they are."""
    return np.where(cs.side_a < 0, 0.0, mu)


def _slip_lines(model: SynthesisModel, cs: _Contacts, mob: _Mobility, D, slide, z, f, mu) -> dict:
    """{ContactId: (3,)} the exact Coulomb slip direction (:func:`coulomb_slip`) of the sliding
    contacts ``slide`` (λ > 0) under the solved forces f (K, 3), z the LCP's (β, λ), μ (K,) the step's
    friction (:func:`_step_friction`)."""
    c = model.options.friction_directions + 1
    du = mob.motion(f)  # Δu of eq. 10
    mu_fn = mu[slide] * z[c * slide]  # μ f_n = μ β_0
    m = model.options.friction_directions // 2  # columns 1 and 1 + m: 90° apart
    Ds = D[slide]
    tangents = (
        Ds[:, :, [1, 1 + m]] if m % 2 == 0 else np.stack([Ds[:, :, 1], cross(cs.normal[slide], Ds[:, :, 1])], axis=2)
    )
    line = coulomb_slip(mob.blocks(slide), du[slide], f[slide], tangents, mu_fn)
    ok = np.isfinite(line).all(axis=1)
    return {cs.ids[i]: tuple(s_i) for i, s_i in zip(slide[ok].tolist(), line[ok].tolist())}


def solve_contact_lcp(
    model: SynthesisModel,
    state: SynthesisState,
    memory: _Memory,
    cs: _Contacts,
    mob: _Mobility,
    cone: _ConeLCP,
    limits: list = (),
    bounds: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, Outcome, LCPResult]:
    """Stage 3 (§7.1.3): the LCP over the contacts on a working set (:func:`working_set_lcp`) and the
    joint-limit rows ``limits`` (LimitId, (L1) of :mod:`solver.limits`) of the step's ``bounds`` (n, 2)
    on θ(k+1) (:func:`_step_limits`, computed when None), each solve warm-started from
    the one before, a failure retried regularised, and then, where the hand's contacts have friction,
    solved again with them frictionless (:attr:`Outcome.FRICTIONLESS`: the LCP of a frictionless
    compliant hand is symmetric positive semidefinite, which Lemke's method solves whenever it is
    feasible; a step with friction can have none, e.g. a palm wedged against a box's edge, and keeping
    the last forces then snaps the hand).  Returns the forces f = D β (K, 3) on side A, the
    limits' torques τ (L,) (N·m), the :class:`Outcome` and the last LCP result (nit: all pivots of the
    step).  When it fails, the contacts that persist keep the last step's forces (τ = 0).  Updates
    ``memory`` (the solved basis; the slip directions of the sliding contacts, which turn their cones
    in the next solve)."""
    opts = model.options
    c, nc = opts.friction_directions + 1, len(cs.ids)
    bounds = _step_limits(model, state) if bounds is None else bounds
    AL, qL = limit_rows(limits, bounds, state.target.theta_r, mob.U.shape[1]) if limits else (None, None)
    tau = np.zeros(len(limits))
    mu = _step_friction(cs, state.target)
    new_lcp = functools.partial(_StepLCP, cs.ids, memory.last_lcp, c, model.clock, limits, model.options.lcp_solver)
    lcp = new_lcp()
    with model.clock.stage("assembly"):
        ws, res, z = working_set_lcp(cone.DU, mob.Sigma, cone.q_cone, mu, cone.work, lcp, AL, qL)
    if lcp.outcome is Outcome.KEPT_PREVIOUS_FORCES and (mu[cs.side_a < 0] > 0).any():
        mu, lcp = _hand_frictionless(cs, mu), new_lcp(before=lcp)  # the frictionless LCP (PSD)
        with model.clock.stage("assembly"):
            ws, res, z = working_set_lcp(cone.DU, mob.Sigma, cone.q_cone, mu, cone.work, lcp, AL, qL)
        if lcp.outcome is not Outcome.KEPT_PREVIOUS_FORCES:
            lcp.outcome = Outcome.FRICTIONLESS
    if lcp.outcome is Outcome.KEPT_PREVIOUS_FORCES:
        kept = dict(zip(state.contacts.ids, state.forces))
        f = np.array([kept.get(key, np.zeros(3)) for key in cs.ids])
    else:
        tau = z[(c + 1) * nc :]
        with model.clock.stage("cones"):
            f = (cone.D @ z[: c * nc].reshape(nc, c, 1))[:, :, 0]  # f = D β
            slide = ws[res.z[c * len(ws) : (c + 1) * len(ws)] > 0]  # λ > 0: sliding
            if opts.align_cones and len(slide):
                memory.slip.update(_slip_lines(model, cs, mob, cone.D, slide, z, f, mu))
        memory.last_lcp = lcp.solves[-1]
    return f, tau, lcp.outcome, replace(lcp.tried[-1], nit=lcp.nit)


# ---------------------------------------------------------------- stage 4: integration


def integrate_step(
    model: SynthesisModel, state: SynthesisState, mob: _Mobility, f: np.ndarray, phibar: dict, tau_limits=None
) -> tuple[np.ndarray, list]:
    """Stage 4: θ(k+1) = θr(k+1) + C(k+1) (Jᵀ f + U_Lᵀ τ) (n,) (eq. 7 without θ_err; tau_limits (n,)
    the joint limits' torques U_Lᵀ τ, None for none), and every dynamic body's Euler step
    φ(k+1) = φ̄ + h M⁻¹ Adᵀ w_world (eq. 3) with w_world = sum ε_b Γᵀ f; Uᵀ f holds Jᵀ f and every
    body's world wrench.  Returns θ(k+1) and the bodies' next states."""
    with model.clock.stage("integration"):
        n, h = model.hand.n, model.h
        g = mob.U.T @ f.reshape(-1)
        hand_torque = g[:n] if tau_limits is None else g[:n] + tau_limits
        theta_new = state.target.theta_r + state.target.compliance * hand_torque
        new_states = list(state.bodies)
        for j, b in enumerate(model.dynamic):
            w_world = g[n + 6 * j : n + 6 * j + 6]
            body, st = model.bodies[b], state.bodies[b]
            phi_new = phibar[b] + h * np.linalg.solve(body.M, adjoint(st.T_world_com).T @ w_world)
            new_states[b] = integrate(st, phi_new, h)
    return theta_new, new_states


@dataclass(slots=True)
class _Step:
    """One solve of a step for a contact set: forces f (K, 3) on side A, the hand's θ(k+1), the
    dynamic bodies' next states, the :class:`Outcome`, the LCP result (None without contacts) and the
    joint limits that held."""

    f: np.ndarray
    theta: np.ndarray
    states: list
    outcome: Outcome
    lcp: LCPResult | None
    limits: tuple = ()  # the LimitIds whose torque held the hand (τ > 0)
    limit_torque: np.ndarray | float = 0.0  # (n,) their torque U_Lᵀ τ on the joints


def _step_limits(model: SynthesisModel, state: SynthesisState) -> np.ndarray:
    """(n, 2) the bounds on θ(k+1) of the step from ``state`` (θ(k) at its start, its target set): the
    hand's limits; in a step of the start-inside ramp (hand contacts frictionless, :func:`_step_friction`)
    also θ(k) ± ω h, the joint speed bound ``depenetration_speed`` as limits of the same LCP, so that the
    step that pushes the hand out is an equilibrium within both (a box in joint space), not a longer
    step scaled back along a straight line that can cut through a corner of the prop."""
    limits = _hand_bounds(model, state.target)
    if state.target.hand_friction or state.theta is None:
        return limits
    reach = model.options.depenetration_speed * model.h
    follows = _follows_reference(state.target)  # they move as θr does, however fast: no speed bound
    lo = np.where(follows, -np.inf, np.maximum(limits[:, 0], state.theta - reach))
    hi = np.where(follows, np.inf, np.minimum(limits[:, 1], state.theta + reach))
    return np.column_stack([np.minimum(lo, hi), hi])


def _hand_bounds(model: SynthesisModel, target: StepTarget) -> np.ndarray:
    """(n, 2) the hand's joint limits in the step towards ``target``, open (±inf) on the joints that
    follow θr (:func:`_follows_reference`): the rig that drives them has its own."""
    return np.where(_follows_reference(target)[:, None], [-np.inf, np.inf], model.hand.limits)


def _solve(model, state, memory, cs, start) -> _Step:
    """Stages 2-4 over the contacts ``cs`` at the step's start, with the joint limits as LCP rows
    (:mod:`solver.limits`): the limits that held the last step and those the target θr passes start
    the set of limit rows; a limit that the solved step still passes joins it and the step is solved
    again (at most n times).  Without contacts the limit rows alone give θr clipped to the limits."""
    phibar = {b: free_velocity(model.bodies[b], state.bodies[b], model.h, model.gravity) for b in model.dynamic}
    mob, cone = assemble(model, state, memory, cs, start.pose, phibar, start.root_motion, start.motions)
    hand_limits, n = _step_limits(model, state), model.hand.n
    use_limits = model.options.joint_limits
    if cone is None:
        f, outcome, res = np.zeros((0, 3)), Outcome.SOLVED, None
        theta_new, states = integrate_step(model, state, mob, f, phibar)
        if use_limits:
            theta_new = clip_to_limits(theta_new, hand_limits)
        return _Step(f, theta_new, states, outcome, res, ())
    limits = []
    if use_limits:
        follows = _follows_reference(state.target)
        carried = [k for k in state.limits if not follows[k.joint]]  # a joint that follows θr has no rows
        limits = list(dict.fromkeys([*carried, *outside_limits(state.target.theta_r, hand_limits)]))
    for _ in range(n + 1):
        f, tau, outcome, res = solve_contact_lcp(model, state, memory, cs, mob, cone, limits, hand_limits)
        tau_gen = np.zeros(n)
        for (j, side), t_j in zip(limits, tau.tolist()):
            tau_gen[j] -= side * t_j  # lower (side -1) pushes θ_j up
        theta_new, states = integrate_step(model, state, mob, f, phibar, tau_gen)
        new = [k for k in outside_limits(theta_new, hand_limits) if k not in limits] if use_limits else []
        if not new or outcome is Outcome.KEPT_PREVIOUS_FORCES:
            break
        limits += new
    if use_limits and outcome is Outcome.KEPT_PREVIOUS_FORCES:
        theta_new = clip_to_limits(theta_new, hand_limits)
    held = tuple(k for k, t_j in zip(limits, tau.tolist()) if t_j > 0)
    return _Step(f, theta_new, states, outcome, res, held, tau_gen)


# ---------------------------------------------------------------- stage 5: look-ahead and corrections


@dataclass(slots=True)
class _LookAhead:
    """Where a solve ended: the hand's pose and the bodies' poses there, the contacts found there
    (``found``, the next step's), and the contacts ``deep`` (indices into ``touch``) that go deeper than
    the tolerance into a surface, with the contact set they were found in and how far along the step
    (α in (0, 1])."""

    pose: Pose
    body_poses: list
    found: _Contacts
    touch: _Contacts
    deep: np.ndarray
    alpha: float


GHOST_ALLOWANCE = 1.0  # m: the gap added to a set-aside proxy's contacts, which no step then closes


def _allowance(cs, target: StepTarget) -> np.ndarray | float:
    """(K,) the overlap (m) the step towards ``target`` lets each contact of ``cs`` keep: the start-inside
    ramp's ``target.overlap`` for a hand contact, none for a body–body contact (0 for all when it is 0),
    and GHOST_ALLOWANCE for the contacts of the proxies an escape sets aside (``target.ghost``)."""
    out = target.overlap * (cs.side_a < 0) if target.overlap > 0 else 0.0
    if target.ghost:
        out = out + GHOST_ALLOWANCE * ((cs.side_a < 0) & np.isin(cs.proxy, target.ghost))
    return out


def _deep(model, cs, target: StepTarget):
    """Indices of the contacts of ``cs`` deeper than the tolerance inside a surface, less the overlap the
    step towards ``target`` allows them (:func:`_allowance`)."""
    sep = cs.separation + _allowance(cs, target)
    return np.flatnonzero(sep < -model.options.penetration_tolerance)


def _first_touch(model, start_pose, end, root, poses_next, target: StepTarget):
    """For a step that moved some proxy more than the margin: the first of the configurations every
    margin along the way (θ interpolated from the start's to the end pose ``end``'s) that is deeper
    than the tolerance inside a surface, as (contacts, deep indices, α); None if none is."""
    hand, margin = model.hand, model.options.margin
    travel = np.linalg.norm(
        transform_points(end.frames[hand.proxy_links], hand.proxy_centers)
        - transform_points(start_pose.frames[hand.proxy_links], hand.proxy_centers),
        axis=1,
    ).max()
    if travel > margin:
        parts = np.ceil(travel / margin)
        for alpha in np.arange(1, parts) / parts:
            pose = Pose(hand, start_pose.theta + alpha * (end.theta - start_pose.theta), root)
            touch = _find_contacts(model, pose.frames, poses_next)
            early = _deep(model, touch, target)
            if len(early):
                return touch, early, alpha
    return None


def look_ahead(model: SynthesisModel, start_pose: Pose, step: _Step, target: StepTarget) -> _LookAhead:
    """Stage 5a: the configuration a solve ends in, its contacts, and those it penetrates deeper than
    the tolerance, looked for every margin along the way when some proxy moved more than the margin
    (so that the first surface it meets gives the constraint, not one it has already gone through)."""
    with model.clock.stage("contacts"):
        root = target.root
        poses_next = _body_poses(model, step.states, target)
        pose_next = Pose(model.hand, step.theta, root)
        found = _find_contacts(model, pose_next.frames, poses_next)
        deep = _deep(model, found, target)
        earlier = _first_touch(model, start_pose, pose_next, root, poses_next, target) if len(deep) else None
        touch, deep, alpha = earlier if earlier is not None else (found, deep, 1.0)
    return _LookAhead(pose_next, poses_next, found, touch, deep, alpha)


def _half_space(model, found, j, start, poses_next, moved) -> dict:
    """Contact j of ``found`` (one the step's result penetrates) as a half-space seen from the step's
    start: the surface point c and normal n of where the step ended, so the constraint n·(x_A − c) >= 0
    holds the A-side point x_A out of the surface's tangent plane there.  A hand proxy's plane is offset
    by what the step's linearisation got wrong: its separation is the gap where the step ended less the
    displacement along n that eq. 10 predicted for it, n·(J Δθ + T_Δ x − x) with moved = (Δθ, T_Δ or
    None), so that a large swing (whose arc the linear model underestimates) is held out by the plane
    as it really moves, not as predicted.  Returns the row's fields (:func:`_rows`)."""
    b, n = found.side_b[j], found.normal[j]
    surf = found.point[j] - found.separation[j] * n  # on body b, where the step ended
    if model.bodies[b].dynamic or model.bodies[b].animated:  # body b back at its start pose
        M = start.body_poses[b] @ invert_transform(poses_next[b])
        surf, n = transform_points(M, surf), M[:3, :3] @ n
    if found.side_a[j] < 0:  # a hand proxy: its centre now
        hand, pose, p = model.hand, start.pose, found.proxy[j]
        link = hand.proxy_links[p]
        center = transform_points(pose.frames[link], hand.proxy_centers[p])
        dtheta, root_motion = moved
        predicted = pose.jacobians(np.array([link]), center[None])[0] @ dtheta
        if root_motion is not None:
            predicted = predicted + transform_points(root_motion, center) - center
        x_a, s0 = center - hand.proxy_radii[p] * n, float(found.separation[j] - n @ predicted)
    else:  # a body's point, back where its body started
        a = found.side_a[j]
        x_a = transform_points(start.body_poses[a] @ invert_transform(poses_next[a]), found.point[j])
        s0 = float(n @ (x_a - surf))
    return dict(
        ids=[found.ids[j]],
        proxy=found.proxy[j],
        link=found.link[j],
        side_a=found.side_a[j],
        side_b=b,
        point=x_a,
        normal=n,
        separation=s0,
        mu=found.mu[j],
    )


def _half_spaces(model, cs, ahead: _LookAhead, start: _Start, step: _Step) -> _Contacts:
    """``cs`` (the contacts the step was solved over) with the contacts ``ahead.deep`` as half-spaces
    seen from the start (:func:`_half_space`).  A new contact is added; for one already in ``cs`` the
    plane is added beside its old one (replacing it lets a proxy sliding into a concave corner swing
    between the two planes from one re-solve to the next; for this one step both must hold), unless
    the two are within ~10° of each other, when the old one is moved (two nearly parallel rows would
    make the LCP degenerate)."""
    rows = [dict(ids=[k], **{f: getattr(cs, f)[i] for f, _ in _FIELDS}) for i, k in enumerate(cs.ids)]
    moved = (ahead.alpha * (step.theta - start.pose.theta), start.root_motion)
    for j in ahead.deep:
        key = ahead.touch.ids[j]
        row = _half_space(model, ahead.touch, j, start, ahead.body_poses, moved)
        mine = [r for r in rows if r["ids"][0].base == key]
        same = [r for r in mine if r["normal"] @ row["normal"] > 0.985]
        if same:
            same[0].update(row, ids=same[0]["ids"])
        else:
            if mine:
                row["ids"] = [key._replace(plane=len(rows))]
            rows.append(row)
    return _Contacts.concat(rows)


@dataclass(slots=True)
class _Corrected:
    """A step's last accepted solve: the solve, the contacts it was solved over, where it ended, and
    the LCP pivots and corrections it took."""

    step: _Step
    contacts: _Contacts
    ahead: _LookAhead
    pivots: int = 0
    corrections: int = 0


def _shallower(best: tuple | None, depth: float, attempt) -> tuple:
    """(depth, attempt) if it ends shallower than ``best`` (depth, attempt) (or there is none), else
    ``best``: of equally deep attempts the first is kept, so the choice is deterministic."""
    return (depth, attempt) if best is None or depth < best[0] else best


def solve_with_corrections(model: SynthesisModel, state: SynthesisState, memory: _Memory, start: _Start) -> _Corrected:
    """Stage 5b: solve (stages 2-4), look where the step ends (:func:`look_ahead`), and if it ends
    inside a surface (a contact the step's linearisation missed or under-estimated: a released finger
    springing onto another surface, a curved surface sliding by) solve again with that surface's
    tangent plane as seen from the start (:func:`_half_spaces`), at most ``max_corrections`` times.
    When the added planes leave no solution (a proxy wedged against a kinematically driven root), the
    last solved attempt is kept, with the penetration it had; when every attempt still ends inside, the
    one that ends shallowest (:func:`_depth_beyond`; the first of equals), so that a step wedged at an
    edge, whose re-solves swing from one side of it to the other, keeps the shallower state."""
    cs, settled, shallowest, pivots, attempt = start.contacts, None, None, 0, 0
    while True:
        st = _solve(model, state, memory, cs, start)
        pivots += st.lcp.nit if st.lcp is not None else 0
        failed = st.outcome is Outcome.KEPT_PREVIOUS_FORCES
        if failed and settled is not None:
            return replace(settled, pivots=pivots, corrections=attempt)
        ahead = look_ahead(model, start.pose, st, state.target)
        done = _Corrected(st, cs, ahead, pivots, attempt)
        if not len(ahead.deep) or failed:
            return done
        shallowest = _shallower(shallowest, _depth_beyond(ahead.found, state.target), done)
        if attempt == model.options.max_corrections:
            return replace(shallowest[1], pivots=pivots, corrections=attempt)
        settled = done
        cs = _half_spaces(model, cs, ahead, start, st)
        attempt += 1


# ---------------------------------------------------------------- the step


def step(model: SynthesisModel, state: SynthesisState) -> SynthesisState:
    """One step from k to k+1 towards ``state.target``: start configuration (contacts) → assembly of
    eq. 10 → working-set LCP with its retries → integration → look-ahead and correction.  Returns the
    next state (its ``report`` says what the step did); ``state`` itself is not changed."""
    start, drift = start_configuration(model, state)
    memory = _Memory(state.last_lcp, dict(state.slip))
    run = solve_with_corrections(model, state, memory, start)
    cs, f, t = run.contacts, run.step.f, state.target
    hand = cs.side_a < 0
    probe = (
        _DriftProbe(
            cs.link[hand],
            cs.point[hand],
            start.pose.frames,
            f[hand],
            t.compliance,
            t.theta_r,
            t.frame,
            run.step.limit_torque,
        )
        if hand.any()
        else None
    )
    found = run.ahead.found
    report = StepReport(
        outcome=run.step.outcome,
        pivots=run.pivots,
        corrections=run.corrections,
        start_penetration=float(max(0.0, -start.contacts.separation.min(initial=0.0))),
        ends_inside=bool(len(_deep(model, found, t))),
        drift=drift,
    )
    return SynthesisState(
        theta=run.step.theta,
        bodies=run.step.states,
        contacts=cs,
        forces=f,
        last_lcp=memory.last_lcp,
        limits=run.step.limits,
        slip=memory.slip,
        drift=probe,
        ahead=_Ahead(run.ahead.pose, t.root, run.ahead.body_poses, found),
        target=t,
        report=report,
        ramp_clock=state.ramp_clock,
        ramp_holds=state.ramp_holds,
        escapes=state.escapes,
        searched=state.searched,
        searches=state.searches,
        escaped=state.escaped,
    )


# ---------------------------------------------------------------- the run


def _check_run(hand, traj, options, compliance_scale, frame_range):
    """IcapError on a trajectory that does not fit the hand or bad options; returns C (T, n) scaled and
    the frame range (start, stop)."""
    if not isinstance(traj, InteractionTrajectory):
        raise IcapError("synthesize: traj must be a solver.InteractionTrajectory")
    T_all, n = traj.theta_r.shape
    if n != hand.n:
        raise IcapError(f"synthesize: the trajectory has {n} joints, the hand model {hand.n}")
    if not np.all(np.isfinite(traj.theta_r)):
        raise IcapError("synthesize: theta_r contains NaN or inf")
    scale = np.broadcast_to(np.asarray(compliance_scale, float), (n,))
    C_all = traj.compliance * scale
    if not np.all(C_all > 0):
        bad = np.argwhere(~(C_all > 0))[0]
        raise IcapError(
            f"synthesize: compliance must be positive; joint {hand.names[bad[1]]!r} has "
            f"{C_all[bad[0], bad[1]]} at frame {bad[0]}"
        )
    options.check()
    start, stop = (0, T_all) if frame_range is None else frame_range
    if not 0 <= start < stop <= T_all:
        raise IcapError(f"synthesize: frame_range {frame_range} outside 0..{T_all}")
    return C_all, (start, stop)


def build_model(
    hand: HandModel,
    traj: InteractionTrajectory,
    scene: Scene,
    options: SynthesisOptions,
    compliance: np.ndarray,
    masses: dict | None = None,
) -> SynthesisModel:
    """The :class:`SynthesisModel` of a run: the scene's bodies (``masses`` {body index: kg} overrides
    on copies, inertia scaled with it: the scene is not changed), one coherent query per (hand or
    moving body, body), the bodies' contact points (only when something moves), the step h = mean
    frame interval / substeps, and the trajectory's θr, C (T, n) (``compliance``, already scaled) and
    root (T, 4, 4)."""
    bodies = list(scene.bodies)
    for b, m in (masses or {}).items():
        body = bodies[b]
        if body.dynamic:
            bodies[b] = replace(body, mass=float(m), inertia=body.inertia * (m / body.mass))
    T_all = len(traj.times)
    for body in bodies:
        if body.animated and len(body.pose) != T_all:
            raise IcapError(
                f"synthesize: body {body.name or '?'!r} has a path of {len(body.pose)} poses, the trajectory "
                f"{T_all} frames"
            )
    dt = np.diff(traj.times).mean() if T_all > 1 else 1.0 / 500
    dynamic = tuple(b for b, body in enumerate(bodies) if body.dynamic)
    body_queries = {
        (a, b): CoherentQuery(body.query)
        for a in dynamic
        for b, body in enumerate(bodies)
        if b != a and not body.dynamic
    }
    points = _contact_points(bodies, options.margin / 2) if dynamic else {}
    root = np.broadcast_to(np.eye(4), (T_all, 4, 4)) if traj.root is None else traj.root
    return SynthesisModel(
        hand=hand,
        bodies=tuple(bodies),
        dynamic=dynamic,
        hand_queries=tuple(CoherentQuery(body.query) for body in bodies),
        body_queries=body_queries,
        points=points,
        friction=scene.friction,
        gravity=scene.gravity,
        h=dt / options.substeps,
        theta_r=traj.theta_r,
        compliance=compliance,
        root=root,
        options=options,
        clock=StageClock(),
    )


def initial_state(model: SynthesisModel, frame: int) -> SynthesisState:
    """The state before the first step: θ = θr(frame), the bodies at rest at their poses, no contacts."""
    return SynthesisState(
        theta=model.theta_r[frame].copy(),
        bodies=[BodyState.initial(b) for b in model.bodies],
        contacts=_Contacts.concat([]),
        forces=np.zeros((0, 3)),
    )


@dataclass
class _Record:
    """The run's output as it is filled in, frame by frame (shapes as in :class:`SynthesisResult`)."""

    theta: np.ndarray
    body_poses: np.ndarray
    proxy_forces: np.ndarray
    theta_err: np.ndarray
    penetration: np.ndarray
    status: np.ndarray
    deviation: np.ndarray
    joint_step: np.ndarray
    allowance: np.ndarray  # (T,) the largest overlap the ramp allowed a proxy at the frame's end (m)
    holds: np.ndarray  # (T,) the ramp's held steps in a row at the frame's end
    ramp: np.ndarray  # (T,) bool: the frame's last step was one of the start-inside ramp's
    escaping: np.ndarray  # (T,) bool: an escape (:func:`_escape_step`) was under way in the frame
    contacts: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    frictionless: list = field(default_factory=list)  # frames with a step solved without the hand's friction
    steps: int = 0
    pivots: int = 0
    corrections: int = 0

    @classmethod
    def empty(cls, T, n, n_bodies, n_proxies):
        return cls(
            np.empty((T, n)),
            np.empty((T, n_bodies, 4, 4)),
            np.zeros((T, n_proxies, 3)),
            np.zeros(T),
            np.zeros(T),
            np.empty(T, dtype=object),
            np.zeros(n),
            np.zeros(T),
            np.zeros(T),
            np.zeros(T, dtype=int),
            np.zeros(T, dtype=bool),
            np.zeros(T, dtype=bool),
        )

    def add_step(self, k: int, report: StepReport, resolving: bool):
        """Count a step of output frame k; its start's penetration unless it re-solves one that ended inside."""
        self.steps += 1
        self.pivots += report.pivots
        self.corrections += report.corrections
        if report.drift is not None:
            self.add_drift(*report.drift)
        if not resolving:
            self.penetration[k] = max(self.penetration[k], report.start_penetration)

    def add_drift(self, k: int, err: float):
        self.theta_err[k] = max(self.theta_err[k], err)

    def add_frame(self, k: int, frame: int, state: SynthesisState, worst: Outcome, model_theta_r=None):
        """Output frame k (trajectory frame ``frame``): the state after its last step; θr of the frame
        (n,) for the deviation |θ − θr|."""
        cs, f = state.contacts, state.forces
        hand = cs.side_a < 0
        self.theta[k] = state.theta
        if model_theta_r is not None:
            np.maximum(self.deviation, np.abs(state.theta - model_theta_r), out=self.deviation)
        if k:
            self.joint_step[k] = np.abs(state.theta - self.theta[k - 1]).max()
        self.body_poses[k] = state.ahead.body_poses
        self.allowance[k] = state.target.overlap
        self.ramp[k] = state.target.overlap > 0 or not state.target.hand_friction
        self.holds[k] = state.ramp_holds
        self.escaping[k] = bool(state.escapes) or bool(state.target.ghost)
        np.add.at(self.proxy_forces[k], cs.proxy[hand], f[hand])
        self.contacts.append(
            dict(
                proxy=cs.proxy,
                pushed=cs.side_a,
                body=cs.side_b,
                point=cs.point,
                normal=cs.normal,
                force=f,
                separation=cs.separation,
            )
        )
        self.status[k] = worst.label
        if worst is Outcome.KEPT_PREVIOUS_FORCES:
            self.failed.append(frame)
        elif worst is Outcome.FRICTIONLESS:
            self.frictionless.append(frame)


def _run_frame(
    model: SynthesisModel, state: SynthesisState, k: int, frame: int, prev: int, record: _Record
) -> tuple[SynthesisState, Outcome]:
    """The steps of output frame k (trajectory frame ``frame``, from ``prev``): θr and C interpolated to
    the end of each substep, each substep solved with its re-solves (:func:`_resolved_step`); a
    substep of the start-inside ramp goes through :func:`_depenetrate`.  Returns the state and the
    frame's worst outcome."""
    opts = model.options
    worst = Outcome.SOLVED
    for sub in range(opts.substeps):
        target = _step_target(model, state, k, frame, prev, (sub + 1) / opts.substeps)
        before = state
        state, outcome = _resolved_step(model, state, target, k, record)
        if target.ramping:
            state, outcome = _depenetrate(model, before, (state, outcome), target, k, record)
            state = _escape_step(model, before, state)
        worst = max(worst, outcome)
    return state, worst


def _resolved_step(model: SynthesisModel, state: SynthesisState, target: StepTarget, k: int, record: _Record):
    """One step towards ``target`` from ``state``; a step that still ends deeper than the tolerance
    inside a surface (a snap that the linearisation at its start could not follow) is solved again from
    where it ended, at the same target, at most ``max_corrections`` times.  If it still ends inside
    after them (a proxy wedged between surfaces, swinging from one linearisation to the other), the
    attempt that ended shallowest is kept (the first of equally deep ones): deterministic, and never
    deeper than the last.  Returns the state and the worst :class:`Outcome` of the attempts."""
    resolves, shallowest, worst = 0, None, Outcome.SOLVED
    while True:
        state = step(model, replace(state, target=target))
        rep = state.report
        worst = max(worst, rep.outcome)
        record.add_step(k, rep, resolving=resolves > 0)
        if not rep.ends_inside or rep.outcome is Outcome.KEPT_PREVIOUS_FORCES:
            return state, worst
        shallowest = _shallower(shallowest, _end_depth(state), state)
        if resolves == model.options.max_corrections:
            return shallowest[1], worst
        resolves += 1
        record.corrections += 1


# ---------------------------------------------------------------- the start-inside ramp


def _ramp_steps(model: SynthesisModel) -> int:
    """The held steps in a row after which the ramp is stalled (:func:`_depenetrate`): as many as its
    schedule has, at least 1 (20 at 500 Hz)."""
    return max(1, int(np.ceil(model.options.depenetration_time / model.h - 1e-9)))


def _ramp_depth(model: SynthesisModel, state: SynthesisState, k: int) -> float:
    """δ (m), the overlap the ramp's schedule allows at the end of the next step of output frame k
    (:func:`solver.limits.allowed_overlap` at the ramp's clock + h; d₀ in frame 0, which settles into the
    first pose); inf once the ramp is stalled (the hand then kept no deeper than it is); 0 without a
    start inside."""
    if model.start_overlap <= 0:
        return 0.0
    if state.ramp_holds >= _ramp_steps(model):
        return np.inf
    t_end = 0.0 if k == 0 else state.ramp_clock + model.h
    return allowed_overlap(model.start_overlap, t_end, model.options.depenetration_time)


def _hand_allowance(model: SynthesisModel, state: SynthesisState, delta: float) -> float:
    """The overlap (m) every hand contact may keep at the next step's end: δ of the schedule; for δ = inf
    (a held or stalled ramp) the depth of the deepest hand proxy at the step's start, so that the hand
    goes no deeper than it is (d₀ for the run's first step; 0 once within the penetration tolerance: the
    ramp is over); 0 when δ is."""
    if not delta > 0:
        return 0.0
    if np.isfinite(delta):
        return delta
    if state.ahead is None:
        return model.start_overlap
    cs = state.ahead.contacts
    rows = (cs.side_a < 0) & ~np.isin(cs.proxy, _ghosts(state))
    depth = -float(cs.separation[rows].min(initial=0.0))
    return depth if depth > model.options.penetration_tolerance else 0.0


def _ghosts(state: SynthesisState) -> tuple:
    """The proxies whose contacts the escapes under way set aside."""
    return tuple(p for e in state.escapes for p in e.moved)


def _ramping(model: SynthesisModel, before: SynthesisState, overlap: float) -> bool:
    """Whether the step from ``before`` to a target that allows ``overlap`` (m) belongs to the ramp: that
    overlap is > 0, or the step before's was (the step that closes it), or the step before was one of
    the ramp's and ended deeper than the tolerance inside a surface (the joint speed bound held it back:
    the ramp goes on, within the bound, until the hand is out, rather than the next step pushing it out
    at any speed) or had a joint at the speed bound (the ramp goes on until the joints have caught up
    with the equilibrium, rather than the first step after it snapping them there), or an escape
    (:func:`_escape_step`) was under way in it."""
    if model.start_overlap <= 0 or before.target is None:
        return bool(model.start_overlap > 0 and overlap > 0)
    last = before.target
    if before.escapes or last.ghost:  # an escape under way, or just ended: the joints catch up within ω
        return True
    behind = not last.hand_friction and (_end_depth(before) > model.options.penetration_tolerance or before.ramp_bound)
    return bool(overlap > 0 or last.overlap > 0 or behind)


def _ahead_at(model: SynthesisModel, theta: np.ndarray, state: SynthesisState) -> _Ahead:
    """``state``'s end moved to the hand configuration θ (n,): the pose and the contacts found there."""
    pose = Pose(model.hand, theta, state.target.root)
    poses = state.ahead.body_poses
    return _Ahead(pose, state.target.root, poses, _find_contacts(model, pose.frames, poses))


def _depenetrate(
    model: SynthesisModel, before: SynthesisState, solved: tuple, target: StepTarget, k: int, record: _Record
) -> tuple[SynthesisState, Outcome]:
    """A step of the start-inside ramp (``state``, from ``before`` towards ``target``), made plausible:

    1. a step whose LCP has no solution at the schedule's overlap (the fingers cannot be pushed out that
       far in one step within their joint limits and the speed bound, :func:`_step_limits`, as
       linearised where the step starts) is solved at the smallest overlap that has a solution
       (:func:`_reachable_overlap`; the clock moves to where the schedule allows it); if even the hand's
       depth has none, it is solved again
       without the limit rows and its θ(k+1) clipped to the limits (the limit-free push out, projected
       onto the joints' ranges; a held step if the limits kept it from the schedule's overlap); if that
       has no solution either, it is solved with the hand kept no deeper than it is (δ = inf in
       :func:`_hand_allowance`), and the ramp's clock does not advance (a held step); if that fails too,
       the hand stays where it was (no snap; the frame is a failed frame);
       after as many steps held back in a row as the schedule has (:func:`_ramp_steps`) it is stalled:
       the hand is kept no deeper than it is from then on, and the run reports what was left inside;
    2. no joint turns faster than ``depenetration_speed`` ω (rad/s): a step (of the limit-free fallback)
       with max_j |θ_j(k+1) − θ_j(k)| > ω h is scaled back to θ(k) + s (θ(k+1) − θ(k)),
       s = ω h / max_j |Δθ_j| (every joint alike, along the step's own direction, so within the limits
       as both ends are), and the clock advances by s h instead of h: the ramp waits for the joints.

    ``solved``: (state, worst outcome) of the step as solved; returns them as made plausible."""
    opts = model.options
    (state, outcome), held, clock = solved, False, None
    follows = _follows_reference(target)
    if outcome is Outcome.KEPT_PREVIOUS_FORCES and opts.joint_limits:
        slower = _reachable_overlap(model, before, target, k, record)
        if slower is not None:
            (state, outcome), clock = slower
    if outcome is Outcome.KEPT_PREVIOUS_FORCES and opts.joint_limits:
        free = replace(model, options=replace(opts, joint_limits=False))
        state, outcome = _resolved_step(free, before, target, k, record)
        theta = clip_to_limits(state.theta, _hand_bounds(model, target))
        if outcome is not Outcome.KEPT_PREVIOUS_FORCES and not np.array_equal(theta, state.theta):
            state = replace(state, theta=theta, ahead=_ahead_at(model, theta, state), drift=None)
            held = _end_depth(state) > opts.penetration_tolerance  # the limits kept it from the schedule
    if outcome is Outcome.KEPT_PREVIOUS_FORCES:
        held = True
        hold = replace(target, overlap=_hand_allowance(model, before, np.inf))
        if hold.overlap != target.overlap:  # else the step as solved was this one (a stalled ramp)
            state, outcome = _resolved_step(model, before, hold, k, record)
        if outcome is Outcome.KEPT_PREVIOUS_FORCES:  # the hand stays where it was (the rig's joints go on)
            theta = np.where(follows, target.theta_r, before.theta)
            state = replace(state, theta=theta, ahead=_ahead_at(model, theta, state), drift=None)
    dtheta = _ramp_turn(before, state, follows)  # the rig's joints: as θr, not scaled
    fastest, bound, s = float(np.abs(dtheta).max()), opts.depenetration_speed * model.h, 1.0
    if fastest > bound:
        s = bound / fastest
        theta = np.where(follows, state.theta, before.theta + s * dtheta)
        state = replace(state, theta=theta, ahead=_ahead_at(model, theta, state), drift=None)
    if clock is not None:  # the schedule waits where the joints could take the hand
        held, s = clock <= before.ramp_clock, max(0.0, clock - before.ramp_clock) / model.h
    stalled = before.ramp_holds >= _ramp_steps(model)
    holds = before.ramp_holds if stalled else (before.ramp_holds + 1 if held else 0)
    advance = 0.0 if held or k == 0 else s * model.h
    bound_held = float(np.abs(_ramp_turn(before, state, follows)).max()) >= bound * (1 - 1e-6)
    return replace(state, ramp_clock=before.ramp_clock + advance, ramp_holds=holds, ramp_bound=bound_held), outcome


def _ramp_turn(before: SynthesisState, state: SynthesisState, follows: np.ndarray) -> np.ndarray:
    """(n,) θ − θ(before) from ``before`` to ``state``, 0 on the joints that follow θr (``follows`` (n,)
    bool): the turns the ramp's speed bound limits."""
    return np.where(follows, 0.0, state.theta - before.theta)


def _reachable_overlap(model: SynthesisModel, before: SynthesisState, target: StepTarget, k: int, record, iters=4):
    """For a ramp step with no solution at the schedule's overlap δ (the joints cannot take the hand that
    far out in one step within their limits and the speed bound, :func:`_step_limits`): the step solved
    at the smallest overlap between δ and the hand's depth at the step's start for which it has one
    (bisection, ``iters`` halvings), and the ramp's clock (s) at which the schedule allows that overlap;
    None when even the depth at the start has none."""
    deepest = _hand_allowance(model, before, np.inf)
    lo, hi = target.overlap, deepest
    if not hi > lo:
        return None
    best = _resolved_step(model, before, replace(target, overlap=hi), k, record)
    if best[1] is Outcome.KEPT_PREVIOUS_FORCES:
        return None
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        tried = _resolved_step(model, before, replace(target, overlap=mid), k, record)
        if tried[1] is Outcome.KEPT_PREVIOUS_FORCES:
            lo = mid
        else:
            hi, best = mid, tried
    ramp = model.options.depenetration_time
    return best, ramp * (1.0 - hi / model.start_overlap) if model.start_overlap > 0 else ramp


MAX_ESCAPE_SEARCHES = 3  # searches of a run: again when the escapes found end with proxies still inside


def _escape_step(model: SynthesisModel, before: SynthesisState, state: SynthesisState) -> SynthesisState:
    """The escape of :mod:`solver.escape` in a ramp step from ``before`` to ``state`` (as solved, with the
    escaping proxies' contacts set aside): once the ramp is overdue (:func:`_overdue`) and no escape is
    under way, the way out is searched for each group of proxies still inside (at most
    MAX_ESCAPE_SEARCHES times a run); while an escape is under way its joints move towards its target
    at the joint speed bound ω h, slower with a longer schedule (:func:`_escape_reach`; the rest of
    the hand as solved); it ends once its proxies are out (the
    contact solve has them again from the next step) or once its joints are there with them still
    inside (the rest of the hand and the root have moved on since the search).  When the last escape
    ends with the hand out, the ramp's schedule is done: the next steps allow no overlap and go on
    within the speed bound."""
    escapes = state.escapes
    if not escapes and state.searches < MAX_ESCAPE_SEARCHES and _overdue(model, state) and model.options.joint_limits:
        searched = _search_escapes(model, state)
        escapes = tuple(e for _, e in searched if e is not None)
        state = replace(state, searched=searched, searches=state.searches + 1, escaped=state.escaped + escapes)
    if not escapes:
        return state
    theta, reach = state.theta.copy(), _escape_reach(model)
    for e in escapes:
        theta[e.joints] = before.theta[e.joints] + np.clip(e.target - before.theta[e.joints], -reach, reach)
    state = replace(state, theta=theta, ahead=_ahead_at(model, theta, state), drift=None)
    inside = [e for e in escapes if _inside(model, state.ahead.contacts, e.proxies)]
    if inside:  # those not there yet go on; those there with proxies still inside end
        left = tuple(e for e in inside if not np.allclose(theta[e.joints], e.target, rtol=0.0, atol=1e-9))
        return replace(state, escapes=left)
    return replace(state, escapes=(), ramp_holds=0, ramp_clock=model.options.depenetration_time)


def _escape_reach(model: SynthesisModel) -> float:
    """The most (rad) an escape's joints turn in a step: the speed bound ω with the default schedule,
    proportionally slower with a longer one, h ω min(1, DEPENETRATION_TIME / t_ramp), so that a user's
    longer Depenetration Time slows the escape as it slows the ramp."""
    opts = model.options
    slower = DEPENETRATION_TIME / opts.depenetration_time if opts.depenetration_time > 0 else 1.0
    return opts.depenetration_speed * min(1.0, slower) * model.h


def _overdue(model: SynthesisModel, state: SynthesisState) -> bool:
    """Whether the ramp that ``state`` belongs to is stalled (:func:`_depenetrate`) or has run twice as
    many steps as its schedule has (:func:`_ramp_steps`) with the hand still inside."""
    steps = (state.target.frame + 1) * model.options.substeps
    return state.ramp_holds >= _ramp_steps(model) or (steps >= 2 * _ramp_steps(model) and _end_depth(state) > 0)


def _proxies_inside(model: SynthesisModel, cs: _Contacts) -> np.ndarray:
    """The hand's proxies (sorted indices) deeper than the tolerance inside a surface in the contacts ``cs``."""
    rows = (cs.side_a < 0) & (cs.separation < -model.options.penetration_tolerance)
    return np.unique(cs.proxy[rows])


def _inside(model: SynthesisModel, cs: _Contacts, proxies) -> bool:
    """Whether any of ``proxies`` is deeper than the tolerance inside a surface in the contacts ``cs``."""
    return bool(np.isin(_proxies_inside(model, cs), proxies).any())


def _movable(state: SynthesisState) -> np.ndarray:
    """(n,) bool: the joints an escape may move in the step towards ``state.target`` (not those that
    follow θr, :func:`_step_target`)."""
    return ~_follows_reference(state.target)


def _proxy_depths(model: SynthesisModel, state: SynthesisState, theta: np.ndarray) -> np.ndarray:
    """(P,) how deep each hand proxy is inside a surface (m; −inf without a contact) with the hand at θ
    (n,) where ``state`` ended (its root and bodies), by the step's contact search."""
    found = _ahead_at(model, theta, state).contacts
    d = np.full(len(model.hand.proxies), -np.inf)
    rows = found.side_a < 0
    np.maximum.at(d, found.proxy[rows], -found.separation[rows])
    return d


def _search_escapes(model: SynthesisModel, state: SynthesisState) -> tuple:
    """((proxies, Escape or None), ...): :func:`solver.escape.find_escape` for each group of the hand's
    proxies deeper than the tolerance where ``state`` ended (:func:`_proxy_depths`)."""
    depth = functools.partial(_proxy_depths, model, state)
    groups = escape_groups(model.hand, _proxies_inside(model, state.ahead.contacts))
    return tuple((g, find_escape(model.hand, state.theta, g, depth, movable=_movable(state))) for g in groups)


def _end_depth(state: SynthesisState) -> float:
    """How deep (m) the step that gave ``state`` ended inside a surface, less the start-inside ramp's
    allowance on the hand's contacts."""
    return _depth_beyond(state.ahead.contacts, state.target)


def _depth_beyond(cs: _Contacts, target: StepTarget) -> float:
    """How deep (m) the deepest of the contacts ``cs`` is inside its surface, less the start-inside
    ramp's allowance of ``target`` on the hand's contacts (0 when none is)."""
    sep = cs.separation + _allowance(cs, target)
    return float(max(0.0, -sep.min(initial=0.0)))


KINEMATIC_COMPLIANCE = 1e-6  # rad/(N·m): a stiffer joint follows θr (a bound rig's wrist), C = 0 in a step


def _follows_reference(target: StepTarget) -> np.ndarray:
    """(n,) bool: the joints that follow θr exactly in the step towards ``target`` (C = 0 there,
    :func:`_step_target`): no limit rows (:func:`_step_limits`), never moved by an escape."""
    return target.compliance == 0


def _step_target(model: SynthesisModel, state: SynthesisState, k: int, frame: int, prev: int, a: float) -> StepTarget:
    """The target of a step ending a fraction ``a`` of the way from trajectory frame ``prev`` to
    ``frame`` (output frame k): θr and C interpolated, then damped from the state's θ by the response
    time ((D1) of :mod:`solver.limits`), the overlap the start-inside ramp allows at its end, and the
    animated bodies' poses there; the hand's contacts frictionless in a step of a ramp that is not stalled
    (:func:`_step_friction`).  A joint stiffer than KINEMATIC_COMPLIANCE (a bound rig's wrist, which the
    rig drives) follows θr exactly: C = 0 there, no damping, no limit rows (:func:`_step_limits`).
    It is no mobility of the step's LCP, so a contact that only it could resolve has no solution,
    rather than one with a force of the order depth / (C ℓ²) (1e8 N for a 2 cm overlap at C = 1e-9)."""
    theta_r = (1 - a) * model.theta_r[prev] + a * model.theta_r[frame]
    C = (1 - a) * model.compliance[prev] + a * model.compliance[frame]
    rigid = C <= KINEMATIC_COMPLIANCE
    damped, C = damped_target(theta_r, C, state.theta, model.h, model.options.response_time)
    theta_r, C = np.where(rigid, theta_r, damped), np.where(rigid, 0.0, C)
    overlap = _hand_allowance(model, state, _ramp_depth(model, state, k))
    ramping = _ramping(model, state, overlap)
    return StepTarget(
        theta_r=theta_r,
        compliance=C,
        root=model.root[frame],
        frame=k,
        overlap=overlap,
        kinematic={b: _path_pose(body, prev, frame, a) for b, body in enumerate(model.bodies) if body.animated},
        hand_friction=not (ramping and state.ramp_holds < _ramp_steps(model)),
        ramping=ramping,
        ghost=_ghosts(state),
    )


def _path_pose(body: Body, prev: int, frame: int, a: float) -> np.ndarray:
    """An animated body's T_world_body a fraction ``a`` of the way from frame ``prev`` to ``frame``: its
    origin linearly, its rotation along the shortest arc (the pose of ``frame`` itself at a = 1)."""
    T0, T1 = body.pose_at(prev), body.pose_at(frame)
    if a >= 1 or prev == frame:
        return T1
    from scipy.spatial.transform import Rotation

    rel = Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).as_rotvec()
    out = np.eye(4)
    out[:3, :3] = T0[:3, :3] @ Rotation.from_rotvec(a * rel).as_matrix()
    out[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    return out


def _start_overlap(model: SynthesisModel, frame: int) -> float:
    """The deepest hand proxy inside a body (m) at θr(frame), the root and the bodies' poses of that
    frame; 0 when within RAMP_MIN_DEPTH (5 mm: a reference that starts pressing into a surface, as a
    capture that starts in contact does, is resolved in the first step, as a penetration of the first
    frame)."""
    hand = model.hand
    frames = Pose(hand, model.theta_r[frame], model.root[frame]).frames
    centers = transform_points(frames[hand.proxy_links], hand.proxy_centers)
    depth = 0.0
    for body in model.bodies:
        T_wb = body.pose_at(frame) if body.animated else body.pose_at(0)
        reach = float(np.ptp(body.vertices, axis=0).max())  # any depth inside it
        _, _, d = body.query.nearest(transform_points(invert_transform(T_wb), centers), hand.proxy_radii + reach)
        depth = max(depth, float(np.nanmax(hand.proxy_radii - d, initial=0.0)))
    return depth if depth > RAMP_MIN_DEPTH else 0.0


def _ramp_frames(record: _Record, sim: SynthesisModel, T: int) -> int:
    """The frames the start-inside ramp took: from the first up to its last step (:func:`_ramping`; T
    when it still runs at the run's end); 0 without a start inside."""
    if sim.start_overlap <= 0:
        return 0
    on = np.flatnonzero(record.ramp)
    return min(int(on[-1]) + 1, T) if len(on) else 1


def _start_report(record: _Record, sim: SynthesisModel, state: SynthesisState, ramp: int) -> tuple[str, list]:
    """The message's note and the issues of a start inside (none without one): the depth, the frames and
    the joint speed bound of the ramp; if it stalled (:func:`_depenetrate`), the frame, the proxies it left
    inside (index and link), how deep, and the joints at their limits on their chains."""
    if sim.start_overlap <= 0:
        return "", []
    d0, hand, opts = sim.start_overlap * 1e3, sim.hand, sim.options
    omega = opts.depenetration_speed
    bound = f"no joint faster than {omega:.3g} rad/s ({np.degrees(omega * sim.h):.3g}° a step)"
    stalled = np.flatnonzero(record.holds >= _ramp_steps(sim))
    cs = state.ahead.contacts
    hand_rows = cs.side_a < 0
    inside = _proxies_inside(sim, cs)
    out = np.flatnonzero(record.penetration[ramp:] <= opts.penetration_tolerance)
    if not record.ramp[-1] and len(out):  # the ramp ended, and the hand is out at the start of a frame
        ramp += int(out[0])  # from where it is out (penetrations after that are the run's, not the start's)
        short, escaped = _escape_note(record, sim, state)
        note = f" ({d0:.3f} mm inside at the start, resolved over {ramp} frames, {bound}{short})"
        return note, [
            f"the trajectory starts {d0:.3f} mm inside a surface (first frame); the overlap is resolved over "
            f"{ramp} frames ({d0 / max(ramp, 1):.3f} mm per frame at most, {bound}){escaped}"
        ]
    deepest = max(0.0, -float(cs.separation[hand_rows].min(initial=0.0))) * 1e3
    note = f" ({d0:.3f} mm inside at the start, NOT resolved: {deepest:.3f} mm still inside at the end)"
    links, chain = _proxy_chains(hand, inside)
    stuck = _at_limits(hand, state.theta)
    at_limit = [hand.names[j] for j in chain if stuck[j]]
    since = f"from frame {int(stalled[0])} " if len(stalled) else ""
    limits = f"; at their limits: {', '.join(at_limit)}" if at_limit else ""
    return note, [
        f"the trajectory starts {d0:.3f} mm inside a surface (first frame) and the ramp found no way out of "
        f"it: {since}no step moved the hand further out ({_ramp_steps(sim)} in a row had no solution within "
        f"the joint limits as linearised where each step starts; {_search_note(sim, state, inside)}), so proxies "
        f"{inside.tolist()} (on {', '.join(hand.names[j] for j in links)}{limits}) are left inside, the hand "
        f"kept no deeper than it is ({deepest:.3f} mm inside at the end); the rest "
        f"of the hand is resimulated as usual ({bound})"
    ] + _pinned_note(sim, state, inside, since)


def _escape_note(record: _Record, sim: SynthesisModel, state: SynthesisState) -> tuple[str, str]:
    """For a ramp that escapes (:func:`_escape_step`) took out: the message's ", part of it by an escape
    in frames a-b" and the issue's "; from frame a no push ... in frames a-b"; ("", "") for none."""
    on = np.flatnonzero(record.escaping)
    found = state.escaped
    if not len(on) or not found:
        return "", ""
    frames = f"{int(on[0])}-{int(on[-1])}"
    joints = ", ".join(sim.hand.names[j] for j in sorted({int(j) for e in found for j in e.joints}))
    proxies = sorted({p for e in found for p in e.proxies})
    links = ", ".join(sim.hand.names[j] for j in _proxy_chains(sim.hand, proxies)[0])
    return f", part of it by an escape in frames {frames}", (
        f"; from frame {int(on[0])} no push moved the hand further out, so the joints {joints} took the "
        f"proxies {proxies} (on {links}) out along a searched path within their limits, their contacts set "
        f"aside, in frames {frames}"
    )


def _search_note(sim: SynthesisModel, state: SynthesisState, inside: np.ndarray) -> str:
    """What the escape search (:mod:`solver.escape`) found for the proxies left ``inside``."""
    if not state.searched:
        why = "joint limits off" if not sim.options.joint_limits else "the run ended first"
        return f"a way out further away was not searched for ({why}): move the prop or the hand's start"
    hand, parts, going = sim.hand, [], {e.proxies for e in state.escapes}
    movable = _movable(state)
    for proxies, e in state.searched:
        carriers = e.joints if e is not None else escape_joints(hand, proxies, movable)
        joints = ", ".join(hand.names[j] for j in carriers)
        if e is None and not len(carriers):
            parts.append(
                f"the joints that carry proxies {list(proxies)} follow θr rigidly (a bound rig's wrist is the "
                f"rig's): move the prop or the hand's start"
            )
        elif e is None:
            parts.append(
                f"no way out within the limits of {joints} for proxies {list(proxies)} either (searched on the "
                f"lines to every corner of their limits and to rest: move the prop or the hand's start)"
            )
        elif proxies in going:
            parts.append(f"proxies {list(proxies)} were still being taken out by {joints} at the end")
        elif np.isin(proxies, inside).any():
            parts.append(
                f"{joints} took proxies {list(proxies)} to the way out found ({state.searches} searches), but they "
                f"were inside again when they got there (the rest of the hand and the root had moved on)"
            )
    return "; ".join(parts) or "a way out was searched for"


def _at_limits(hand: HandModel, theta: np.ndarray) -> np.ndarray:
    """(n,) bool: the joints of θ (n,) at one of their limits (within 1e-6 rad)."""
    lo, hi = hand.limits.T
    return np.minimum(theta - lo, hi - theta) < 1e-6


def _proxy_chains(hand: HandModel, proxies) -> tuple[list, np.ndarray]:
    """(the links the proxies ride on, sorted; the joints on those links' chains from the root)."""
    links = sorted({int(hand.proxy_links[p]) for p in proxies})
    chain = np.flatnonzero(hand.ancestors[links].any(axis=0)) if links else np.zeros(0, int)
    return links, chain


def _pinned_note(sim: SynthesisModel, state: SynthesisState, inside: np.ndarray, since: str) -> list:
    """The issue (a list of one str, or none) naming the proxies of ``inside`` that no joint can move out:
    every joint on their link's chain is at a limit at the run's end (a palm against a prop with the
    wrist at its limits), so only the root, which the capture drives, could carry them out; with their
    depth (m, the deepest of their contacts) and the frame the ramp stalled (``since``)."""
    hand, cs = sim.hand, state.ahead.contacts
    stuck = _at_limits(hand, state.theta) | _follows_reference(state.target)
    pinned = [int(p) for p in inside if stuck[hand.ancestors[hand.proxy_links[p]]].all()]
    if not pinned:
        return []
    rows = (cs.side_a < 0) & np.isin(cs.proxy, pinned)
    depth = -float(cs.separation[rows].min(initial=0.0)) * 1e3
    links, chain = _proxy_chains(hand, pinned)
    return [
        f"proxies {pinned} (on {', '.join(hand.names[j] for j in links)}) stay up to {depth:.3f} mm inside "
        f"{since}to the end because no joint can move them out: every joint that carries them "
        f"({', '.join(hand.names[j] for j in chain)}) is at a limit or follows θr (a bound rig's wrist), so "
        f"only the root, which the capture or the rig drives, could carry them out"
    ]


def _eq7_figure(record: _Record, first: int) -> str:
    """The message's eq. 7 error: the largest ``theta_err`` from frame ``first`` on, less the frames whose
    last step the ramp held where the hand was (no equilibrium is solved there), in degrees; "not
    defined" when no frame is left."""
    err = record.theta_err[first:][record.holds[first:] == 0]
    return f"{np.degrees(err.max()):.3g}°" if len(err) else "not defined"


def _frame_list(frames: list) -> str:
    """ ": f1, f2, ..." (the first ten frames, "..." after them), or "" for none."""
    return f": {', '.join(map(str, frames[:10]))}{' ...' if len(frames) > 10 else ''}" if frames else ""


def _summary(record: _Record, sim: SynthesisModel, state: SynthesisState, T: int, ramp: int) -> tuple[str, list]:
    """The run's message and issues (the figures of :class:`SynthesisResult`; ``ramp`` the frames of the
    start-inside ramp, after which penetration and joint steps are counted)."""
    end_pen = max(0.0, -float(state.ahead.contacts.separation.min(initial=0.0))) if state.ahead is not None else 0.0
    pen = record.penetration
    after = min(ramp + 1, T) if sim.start_overlap > 0 else 1
    later = max(pen[after:].max(initial=0.0), end_pen)
    failed = record.failed
    listed = _frame_list(failed)
    dev = record.deviation
    worst = int(dev.argmax())
    start_note, start_issues = _start_report(record, sim, state, ramp)
    steps_from, in_ramp = (after, "") if after < T else (1, " (in the unresolved ramp)")
    msg = (
        f"{T} frames ({record.steps} steps), {len(failed)} failed frames{listed}; max penetration "
        f"{later * 1e3:.3f} mm after the start{start_note}, max deviation {np.degrees(dev[worst]):.3g}° "
        f"({sim.hand.names[worst]}, the largest |θ − θr|), max joint step "
        f"{np.degrees(record.joint_step[steps_from:].max(initial=0.0)):.3g}°/frame{in_ramp}, eq. 7 error "
        f"{_eq7_figure(record, steps_from)}{in_ramp}, {record.corrections} corrected steps"
    )
    issues = []
    if failed:
        issues.append(f"{len(failed)} frames kept the previous forces (their contact LCP failed){listed}")
    if record.frictionless:
        issues.append(
            f"{len(record.frictionless)} frames had a step solved with the hand's contacts frictionless (its "
            f"LCP with friction had no solution){_frame_list(record.frictionless)}"
        )
    issues += start_issues
    if later > 1e-3:
        issues.append(f"the hand goes {later * 1e3:.3f} mm inside a surface after the start")
    return msg, issues


def synthesize(
    model: HandModel,
    traj: InteractionTrajectory,
    scene: Scene,
    friction_directions: int = 8,
    *,
    compliance_scale=1.0,
    frame_range: tuple | None = None,
    substeps: int = 1,
    margin: float = 0.002,
    masses: dict | None = None,
    on_frame=None,
    penetration_tolerance: float = 5e-5,
    max_corrections: int = 4,
    align_cones: bool = True,
    joint_limits: bool = True,
    response_time: float = 0.0,
    depenetration_time: float = DEPENETRATION_TIME,
    lcp_solver: Callable = lemke,
    depenetration_speed: float = DEPENETRATION_SPEED,
) -> SynthesisResult:
    """Replay ``traj`` (an :class:`InteractionTrajectory`: θr, C, root) against ``scene``.

    friction_directions: tangents of the polyhedral friction cone (2m, even).  compliance_scale: a
    scalar or (n,) per joint, multiplying C (a joint whose scaled C is at most KINEMATIC_COMPLIANCE,
    1e-6 rad/(N·m), e.g. a bound rig's wrist, follows θr exactly: see :func:`_step_target`).
    frame_range: (start, stop) frames of the trajectory.
    substeps: steps per frame.  margin (m): contacts are kept up to this separation.  masses: optional
    {body index: mass} overrides (inertia scaled with it).  on_frame(k, T): progress callback.
    penetration_tolerance (m), max_corrections: a step whose result penetrates a surface deeper than
    the tolerance is solved again with that contact's tangent plane at the end of the step (found by
    the look-ahead query that the next step needs anyway), at most ``max_corrections`` times; if it
    still ends inside, it is solved again from where it ended (at most ``max_corrections`` times more).
    align_cones: turn each contact's polyhedral cone so that an edge lies along the slip that exact
    Coulomb friction gave it in the last step (a sliding contact then gets μ f_n against its slip
    instead of the nearest of the 2m fixed directions); False keeps every cone on the world x axis.
    joint_limits: the hand's limits (``HandModel.limits``) as unilateral rows of each step's LCP
    (:mod:`solver.limits`); False lets the joints pass them, as before.  response_time τ_r (s): joint
    damping, a first-order response (D1) with which a finger that loses its equilibrium moves to the
    new one (default 0: quasi-static, each step at equilibrium, as before, bit for bit; see
    :mod:`solver.limits` for why 0 and when to use about 0.02 s).
    lcp_solver: the LCP solver of every step (default :func:`solver.lemke`; another with its signature
    and :class:`LCPResult`, e.g. to compare solvers or to make steps fail in a test).
    depenetration_time (s): when θr's first frame puts the hand d₀ inside a body, deeper than
    ``solver.limits.RAMP_MIN_DEPTH`` (5 mm; a shallower start, e.g. a reference that starts pressing,
    is resolved in the first step, as before), the overlap allowed
    falls linearly from d₀ to 0 over this time (default 0.04 s: 20 frames at 500 Hz), so the fingers
    are pushed out at d₀ / depenetration_time at most (reported in ``issues`` and ``message``).
    depenetration_speed ω (rad/s, default ``solver.limits.DEPENETRATION_SPEED`` = 40 rad/s, about the
    fastest voluntary finger motion: 4.6° a step at 500 Hz): while the ramp resolves a start inside, no
    joint turns faster than ω (θ(k) ± ω h are limit rows of the ramp's steps); where the schedule asks
    more, the ramp waits (it then takes more than depenetration_time: ``start_frames``), and it goes on
    while a joint is at that bound.  A ramp step with no solution is held back (the hand
    kept no deeper than it is, no snap); held back for as many steps in a row as the ramp has, the ramp
    is stalled and ``issues`` says what it left inside (e.g. a body the hand cannot leave within its
    joint limits).
    Returns a :class:`SynthesisResult`.  IcapError (a ValueError) on mismatched lengths, C <= 0 or bad
    options.  The stages of a step: :func:`step`.
    """
    options = SynthesisOptions(
        friction_directions,
        substeps,
        margin,
        penetration_tolerance,
        max_corrections,
        align_cones,
        joint_limits,
        response_time,
        depenetration_time,
        lcp_solver,
        depenetration_speed,
    )
    C_all, (start, stop) = _check_run(model, traj, options, compliance_scale, frame_range)
    sim = build_model(model, traj, scene, options, C_all, masses)
    sim = replace(sim, start_overlap=_start_overlap(sim, start))
    T = stop - start
    state = initial_state(sim, start)
    record = _Record.empty(T, model.n, len(sim.bodies), len(model.proxies))
    for k in range(T):
        frame = start + k
        prev = frame - 1 if k else frame  # frame 0: settle into the trajectory's first pose
        state, worst = _run_frame(sim, state, k, frame, prev, record)
        record.add_frame(k, frame, state, worst, model_theta_r=traj.theta_r[frame])
        if on_frame is not None:
            on_frame(k, T)
    if state.drift is not None:
        record.add_drift(state.drift.frame, _measure_drift(state.ahead.pose, state.drift))
    ramp = _ramp_frames(record, sim, T)
    msg, issues = _summary(record, sim, state, T, ramp)
    return _result(traj.times[start:stop], record, sim, msg, issues, ramp)


def _result(times, record: _Record, sim: SynthesisModel, msg: str, issues: list, ramp: int) -> SynthesisResult:
    """The :class:`SynthesisResult` of a finished run."""
    failed = record.failed
    return SynthesisResult(
        times=times,
        theta=record.theta,
        body_poses=record.body_poses,
        proxy_forces=record.proxy_forces,
        contacts=record.contacts,
        lcp_status=record.status,
        failed_frames=failed,
        theta_err=record.theta_err,
        penetration=record.penetration,
        timings=sim.clock.seconds,
        success=not failed,
        status="ok" if not failed else "failed frames",
        message=msg,
        steps=record.steps,
        pivots=record.pivots,
        corrections=record.corrections,
        issues=issues,
        deviation=record.deviation,
        joint_step=record.joint_step,
        start_overlap=sim.start_overlap,
        start_frames=ramp,
    )
