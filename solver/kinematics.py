"""Kinematics of a branching tree of hinge joints (notes §6.1, eq. 2, 4, 5, 6).

The tree is stored as arrays in the manner of Featherstone's spatial_v2: joint ``i`` moves link ``i``,
``parents[i] < i`` (``-1`` for the root frame), so a forward pass in index order sees every parent
before its children and a Jacobian is a walk up the parents.

Frames (``T_a_b`` maps b coordinates to a coordinates):

* ``root``: the hand's base frame (the forearm at the wrist); its pose in the world is ``T_world_root``.
* joint ``i``'s frame: ``offsets[i]`` in its parent link's frame (the root frame when ``parents[i] == -1``);
* link ``i``'s frame: joint ``i``'s frame rotated by ``θ_i`` about ``axes[i]`` (a unit vector in joint
  ``i``'s frame), so ``T_parent_link = offsets[i] @ Rot(axes[i], θ_i)``.

Spatial Jacobian ``J`` (world coordinates, twists (ω, v) with v the velocity of the point at the world
origin): column ``j`` is the twist of link ``j`` for ``θ̇_j = 1``, ``(a_j, p_j × a_j)`` with ``a_j`` the
hinge axis and ``p_j`` the joint origin in the world.  ``S_i`` selects the joints on the path from the
root to link ``i``; ``φ_i = J S_i θ̇`` and the velocity of a point r on link i is ``J_i θ̇`` with
``J_i = Γ(r) J S_i`` (eq. 4), i.e. column ``j`` is ``a_j × (r − p_j)`` for ancestors ``j`` of ``i``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .errors import IcapError
from .spatial import cross, is_rotation, skew

__all__ = [
    "Sphere",
    "HandModel",
    "forward_kinematics",
    "spatial_jacobian",
    "point_jacobian",
    "point_jacobians",
    "world_poses",
    "selection",
    "effective_compliance",
    "Pose",
    "save_hand_model",
    "load_hand_model",
    "HAND_MODEL_FORMAT",
    "HAND_MODEL_VERSION",
]

HAND_MODEL_FORMAT = "icap.HandModel"
HAND_MODEL_VERSION = 1


@dataclass(frozen=True)
class Sphere:
    """A collision proxy: a sphere of ``radius`` (m) centred at ``center`` (3,) in link ``link``'s frame."""

    link: int
    center: tuple
    radius: float


class HandModel:
    """A static tree of ``n`` hinge joints; nothing in it changes during a capture or a simulation.

    Parameters
    ----------
    names : sequence of n str, unique, non-empty.  By convention a name ``"bone.dof"`` groups the
        hinges that move one bone (the add-on keys one property array per bone).
    parents : (n,) int, ``parents[i] < i``; ``-1`` for joints attached to the root frame.
    offsets : (n, 4, 4) pose of joint i's frame in its parent link's frame at θ = 0 (``T_parent_joint``).
    axes : (n, 3) hinge axis in joint i's frame; normalised on construction.
    proxies : sequence of :class:`Sphere` (or ``(link, center, radius)``); ``link`` may be an index or a name.
    limits : optional (n, 2) lower and upper joint angle (rad); default ``(-π, π)``.

    Raises IcapError naming the joint (or proxy) when the tree is not topological, an axis is zero or
    not finite, an offset is not a rigid transform, or a shape is wrong.
    """

    def __init__(self, names, parents, offsets, axes, proxies=(), limits=None):
        names = _check_names(names)
        parents = _check_parents(parents, names)
        offsets = _check_offsets(offsets, names)
        axes = _check_axes(axes, names)
        limits = _check_limits(limits, names)
        spheres = _check_proxies(proxies, names)
        self.names = tuple(names)
        self.parents = parents
        self.offsets = offsets
        self.axes = axes
        self.limits = limits
        self.proxies = tuple(spheres)
        self._proxy_links = np.array([s.link for s in spheres], dtype=np.int64)
        self._proxy_centers = np.array([s.center for s in spheres], dtype=float).reshape(-1, 3)
        self._proxy_radii = np.array([s.radius for s in spheres], dtype=float)
        for a in (
            self.parents,
            self.offsets,
            self.axes,
            self.limits,
            self._proxy_links,
            self._proxy_centers,
            self._proxy_radii,
        ):
            a.setflags(write=False)
        self._rodrigues, self._local_t = _forward_pass_terms(offsets, axes)
        self.ancestors = _ancestors(parents)
        self._levels = _levels(parents)
        self._level_order = _level_order(self._levels, self._local_t)

    @property
    def n(self) -> int:
        """Number of hinge joints (= links)."""
        return len(self.names)

    @property
    def proxy_links(self) -> np.ndarray:
        """(n_proxies,) link index of each proxy (read-only)."""
        return self._proxy_links

    @property
    def proxy_centers(self) -> np.ndarray:
        """(n_proxies, 3) proxy centres in their link frames (read-only)."""
        return self._proxy_centers

    @property
    def proxy_radii(self) -> np.ndarray:
        """(n_proxies,) proxy radii (m) (read-only)."""
        return self._proxy_radii

    def index(self, link: int | str) -> int:
        """The index of a joint/link given by name or index; IcapError if there is none."""
        if isinstance(link, (str,)):
            try:
                return self.names.index(link)
            except ValueError:
                raise IcapError(f"HandModel has no joint named {link!r}") from None
        i = int(link)
        if not 0 <= i < self.n:
            raise IcapError(f"HandModel has no joint {i} (it has {self.n})")
        return i

    def children(self, i: int) -> list[int]:
        """Indices of the joints whose parent is ``i`` (``-1`` for the root)."""
        return [int(j) for j in np.flatnonzero(self.parents == i)]

    def __repr__(self):
        return f"HandModel(n={self.n}, proxies={len(self.proxies)}, roots={self.children(-1)})"

    def to_dict(self) -> dict:
        """A JSON-ready description (format and version included)."""
        return {
            "format": HAND_MODEL_FORMAT,
            "version": HAND_MODEL_VERSION,
            "names": list(self.names),
            "parents": self.parents.tolist(),
            "offsets": self.offsets.tolist(),
            "axes": self.axes.tolist(),
            "limits": self.limits.tolist(),
            "proxies": [
                {"link": self.names[s.link], "center": list(s.center), "radius": s.radius} for s in self.proxies
            ],
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "HandModel data") -> HandModel:
        """Inverse of :meth:`to_dict`; IcapError naming ``source`` and the field on bad data."""
        if not isinstance(d, dict):
            raise IcapError(f"{source}: expected a JSON object, found {type(d).__name__}")
        if d.get("format") != HAND_MODEL_FORMAT:
            raise IcapError(f"{source}: field 'format' is {d.get('format')!r}, expected {HAND_MODEL_FORMAT!r}")
        if d.get("version") != HAND_MODEL_VERSION:
            raise IcapError(
                f"{source}: HandModel file version {d.get('version')!r} is not supported "
                f"(this icap reads version {HAND_MODEL_VERSION})"
            )
        for field in ("names", "parents", "offsets", "axes"):
            if field not in d:
                raise IcapError(f"{source}: missing field {field!r}")
        proxies = []
        for k, p in enumerate(d.get("proxies", [])):
            if not isinstance(p, dict) or not {"link", "center", "radius"} <= p.keys():
                raise IcapError(f"{source}: proxies[{k}] needs fields 'link', 'center', 'radius'")
            proxies.append((p["link"], p["center"], p["radius"]))
        try:
            return cls(d["names"], d["parents"], d["offsets"], d["axes"], proxies=proxies, limits=d.get("limits"))
        except (TypeError, ValueError) as e:
            raise IcapError(f"{source}: {e}") from None


# ---------------------------------------------------------------- HandModel's checks and precomputation


def _check_names(names):
    """The joint names as str; IcapError on none, an empty one or a repeated one."""
    names = [str(s) for s in names]
    if not names:
        raise IcapError("HandModel: a hand needs at least one joint")
    seen = {}
    for i, s in enumerate(names):
        if not s:
            raise IcapError(f"HandModel: joint {i} has an empty name")
    for i, s in enumerate(names):
        if s in seen:
            raise IcapError(f"HandModel: joint name {s!r} is used by joints {seen[s]} and {i}")
        seen[s] = i
    return names


def _check_parents(parents, names):
    """parents (n,) int64 with -1 <= parents[i] < i; IcapError naming the joint otherwise."""
    n = len(names)
    parents = np.asarray(parents)
    if parents.shape != (n,):
        raise IcapError(f"HandModel: parents has shape {parents.shape}, expected ({n},) for {n} names")
    if not np.issubdtype(parents.dtype, np.integer):
        if not np.all(np.isfinite(parents)) or np.any(parents != np.round(parents)):
            raise IcapError("HandModel: parents must be integers")
        parents = parents.astype(int)
    parents = parents.astype(np.int64)
    for i in range(n):
        if not -1 <= parents[i] < i:
            raise IcapError(
                f"HandModel: joint {i} ({names[i]!r}) has parent {parents[i]}; parents must satisfy "
                f"-1 <= parents[i] < i (joints in topological order)"
            )
    return parents


def _check_offsets(offsets, names):
    """offsets (n, 4, 4) rigid transforms T_parent_joint; IcapError naming the joint otherwise."""
    n = len(names)
    offsets = np.asarray(offsets, dtype=float)
    if offsets.shape != (n, 4, 4):
        raise IcapError(f"HandModel: offsets has shape {offsets.shape}, expected ({n}, 4, 4)")
    finite = np.isfinite(offsets).all(axis=(1, 2))
    bottom = np.isclose(offsets[:, 3], [0, 0, 0, 1], atol=1e-9).all(axis=1)  # as np.allclose per joint
    rot = np.zeros(n, bool)
    rot[finite] = is_rotation(offsets[finite, :3, :3], tol=1e-6)
    for i in np.flatnonzero(~(finite & bottom & rot)):  # the first bad joint, named
        T = offsets[i]
        if not finite[i]:
            raise IcapError(f"HandModel: offset of joint {i} ({names[i]!r}) is not finite")
        if not bottom[i]:
            raise IcapError(f"HandModel: offset of joint {i} ({names[i]!r}) has last row {T[3]}, expected [0, 0, 0, 1]")
        raise IcapError(
            f"HandModel: offset of joint {i} ({names[i]!r}) has a rotation part that "
            f"is not orthonormal with determinant +1"
        )
    return offsets


def _check_axes(axes, names):
    """axes (n, 3) normalised; IcapError naming a joint whose axis is zero or not finite."""
    n = len(names)
    axes = np.asarray(axes, dtype=float)
    if axes.shape != (n, 3):
        raise IcapError(f"HandModel: axes has shape {axes.shape}, expected ({n}, 3)")
    norms = np.linalg.norm(axes, axis=1)
    for i in range(n):
        if not np.isfinite(norms[i]) or norms[i] < 1e-12:
            raise IcapError(
                f"HandModel: axis of joint {i} ({names[i]!r}) is {axes[i]}: it must be a finite non-zero vector"
            )
    return axes / norms[:, None]


def _check_limits(limits, names):
    """limits (n, 2) finite, lower <= upper (default (-π, π)); IcapError naming the joint otherwise."""
    n = len(names)
    if limits is None:
        limits = np.tile([-np.pi, np.pi], (n, 1))
    limits = np.asarray(limits, dtype=float)
    if limits.shape != (n, 2):
        raise IcapError(f"HandModel: limits has shape {limits.shape}, expected ({n}, 2)")
    for i in range(n):
        if not np.all(np.isfinite(limits[i])) or limits[i, 0] > limits[i, 1]:
            raise IcapError(
                f"HandModel: limits of joint {i} ({names[i]!r}) are {limits[i]}: they "
                f"must be finite with lower <= upper"
            )
    return limits


def _check_proxies(proxies, names):
    """The proxies as :class:`Sphere` with link indices; IcapError naming the proxy when its link,
    centre or radius is wrong."""
    n = len(names)
    index = {s: i for i, s in enumerate(names)}
    spheres = []
    for k, pr in enumerate(proxies):
        link, center, radius = (pr.link, pr.center, pr.radius) if isinstance(pr, Sphere) else pr
        if isinstance(link, str):
            if link not in index:
                raise IcapError(f"HandModel: proxy {k} is on link {link!r}, which is not a joint name")
            link = index[link]
        link = int(link)
        if not 0 <= link < n:
            raise IcapError(f"HandModel: proxy {k} is on link {link}, outside 0..{n - 1}")
        center = np.asarray(center, dtype=float)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise IcapError(
                f"HandModel: proxy {k} on link {names[link]!r} has centre {center}, expected 3 finite numbers"
            )
        radius = float(radius)
        if not np.isfinite(radius) or radius <= 0:
            raise IcapError(f"HandModel: proxy {k} on link {names[link]!r} has radius {radius}; it must be positive")
        spheres.append(Sphere(link, tuple(center.tolist()), radius))
    return spheres


def _forward_pass_terms(offsets, axes):
    """Precomputed for the forward pass.  T_parent_link(θ) = [[R_off Rot(a, θ), p_off], [0, 1]] and
    R_off Rot(a, θ) = R_off + sin θ R_off [a] + (1 - cos θ) R_off [a]²  (Rodrigues), so with the
    transposed world rotation of the parent stored as Rt = (R_world_parent(t)ᵀ)_t, a (3, 3T) matrix,
    one product  [R_offᵀ; (R_off [a])ᵀ; (R_off [a]²)ᵀ; p_offᵀ; (R_off a)ᵀ] @ Rt (11 x 3T) gives the
    three rotation terms, R_world_parent p_off and the world hinge axis (Rot(a, θ) leaves a fixed) of
    link i for every frame.  Returns the Rodrigues terms (3, n, 3, 3) and the local rows (n, 11, 3)."""
    A = skew(axes)
    R_off = offsets[:, :3, :3]
    rodrigues = np.stack([R_off, R_off @ A, R_off @ A @ A])  # (3, n, 3, 3)
    local_t = np.ascontiguousarray(
        np.concatenate(
            [*np.swapaxes(rodrigues, 2, 3), offsets[:, None, :3, 3], (R_off @ axes[:, :, None]).swapaxes(1, 2)], axis=1
        )
    )  # (n, 11, 3)
    return rodrigues, local_t


def _ancestors(parents):
    """ancestors[i, j] (n, n) bool, read-only: joint j lies on the path from the root to link i (j == i
    included): S_i's diagonal (eq. 4)."""
    n = len(parents)
    anc = np.zeros((n, n), dtype=bool)
    for i in range(n):
        anc[i, i] = True
        if parents[i] >= 0:
            anc[i] |= anc[parents[i]]
    anc.setflags(write=False)
    return anc


def _levels(parents):
    """For one configuration at a time (the synthesis): joints grouped by depth (parents come first in
    index order), as [(joints (m,), their parents (m,))], so that the pass composes each level's
    transforms in one batched product."""
    n = len(parents)
    depth = np.zeros(n, dtype=np.int64)
    for i in range(n):
        depth[i] = 0 if parents[i] < 0 else depth[parents[i]] + 1
    return [(lv, parents[lv]) for lv in (np.flatnonzero(depth == d) for d in range(int(depth.max(initial=-1)) + 1))]


def _level_order(levels, local_t):
    """For the batched forward pass: the joints ordered by depth (order (n,)), the inverse
    permutation (or None when the order is the identity), each level as a slice ``(start, stop,
    parents' positions in that order or None for the root frame)``, and the local rows of
    :func:`_forward_pass_terms` in that order."""
    order = np.concatenate([lv for lv, _ in levels] or [np.zeros(0, np.int64)])
    pos = np.argsort(order)
    slices, at = [], 0
    for lv, par in levels:
        slices.append((at, at + len(lv), None if par[0] < 0 else pos[par]))
        at += len(lv)
    identity = bool(np.all(order == np.arange(len(order))))
    return order, None if identity else pos, slices, np.ascontiguousarray(local_t[order])


def save_hand_model(model: HandModel, path) -> None:
    """Write ``model`` as a versioned JSON file (format ``icap.HandModel``, version 1)."""
    Path(path).write_text(json.dumps(model.to_dict(), indent=1))


def load_hand_model(path) -> HandModel:
    """Read a HandModel JSON file; IcapError naming the file and what is wrong."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise IcapError(f"{path}: not valid JSON ({e})") from None
    except UnicodeDecodeError:
        raise IcapError(f"{path}: not a text (JSON) file") from None
    return HandModel.from_dict(d, source=str(path))


def _batch_theta(model, theta):
    theta = np.asarray(theta, dtype=float)
    if theta.ndim not in (1, 2) or theta.shape[-1] != model.n:
        raise IcapError(f"theta has shape {theta.shape}, expected ({model.n},) or (T, {model.n})")
    return np.atleast_2d(theta), theta.ndim == 1


def _batch_root(root, T):
    if root is None:
        return None
    root = np.asarray(root, dtype=float)
    if root.shape == (4, 4):
        return np.broadcast_to(root, (T, 4, 4))
    if root.shape != (T, 4, 4):
        raise IcapError(f"root has shape {root.shape}, expected (4, 4) or ({T}, 4, 4)")
    return root


def world_poses(model: HandModel, theta: np.ndarray, root: np.ndarray | None) -> tuple:
    """The forward pass in a frame-last layout (contiguous over frames).

    theta ``(T, n)``, root ``(T, 4, 4)`` or None -> ``W (n, 3, 3, T)`` with ``W[i, r, c, t] =
    R_world_link_i(t)[c, r]``, link origins ``P (n, 3, T)`` and world hinge axes ``A (n, 3, T)``.
    ``R_world_link_i = R_world_parent R_off (I + sin θ [a] + (1 - cos θ) [a]²)`` and
    ``p_world_link_i = R_world_parent p_off + p_world_parent``: per depth level of the tree one
    batched (11 x 3) @ (3 x 3T) product (one per joint of the level) and a few vector operations.
    """
    T, n = theta.shape
    if T == 1:
        return _frame_last(*_world_poses_one(model, theta[0], None if root is None else root[0]))
    order, inverse, levels, local_t = model._level_order
    theta_t = theta.T[order]  # (n, T) in depth order: one contiguous row per joint
    s, c1 = np.sin(theta_t), 1.0 - np.cos(theta_t)
    W = np.empty((n, 3, 3, T))
    P = np.empty((n, 3, T))
    A = np.empty((n, 3, T))
    if root is None:
        W_root = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, T)).reshape(3, 3 * T)
        P_root = np.zeros((3, 1))
    else:
        W_root = np.ascontiguousarray(root[:, :3, :3].transpose(2, 1, 0)).reshape(3, 3 * T)
        P_root = np.ascontiguousarray(root[:, :3, 3].T)
    for a, b, par in levels:  # all joints of one depth at once, a slice of the depth order
        Wp, Pp = (W_root, P_root) if par is None else (W[par].reshape(b - a, 3, 3 * T), P[par])
        Y = np.matmul(local_t[a:b], Wp).reshape(b - a, 11, 3, T)
        Wl = W[a:b]
        np.multiply(Y[:, 3:6], s[a:b, None, None], out=Wl)
        Wl += Y[:, 0:3]
        Wl += Y[:, 6:9] * c1[a:b, None, None]
        np.add(Y[:, 9], Pp, out=P[a:b])
        A[a:b] = Y[:, 10]
    if inverse is not None:
        W, P, A = W[inverse], P[inverse], A[inverse]
    return W, P, A


#: The former private name, kept for solver/markerset.py (owned elsewhere) until it imports world_poses.
_world_poses = world_poses


def _world_poses_one(model, theta, root):
    """T_world_link ``(n, 4, 4)`` and the world joint axes ``(n, 3)`` for one configuration theta
    ``(n,)``, root ``(4, 4)`` or None: the local transforms of all joints at once (Rodrigues), then one
    batched 4 x 4 product per depth level, ``T_world_link[level] = T_world_link[parent] @
    T_parent_link[level]``."""
    n = model.n
    R0, R1, R2 = model._rodrigues
    local = np.empty((n, 4, 4))
    local[:, :3, :3] = R0 + np.sin(theta)[:, None, None] * R1 + (1.0 - np.cos(theta))[:, None, None] * R2
    local[:, :3, 3] = model.offsets[:, :3, 3]
    local[:, 3] = (0.0, 0.0, 0.0, 1.0)
    world = np.empty((n, 4, 4))
    for level, par in model._levels:
        world[level] = (
            (local[level] if root is None else root @ local[level]) if par[0] < 0 else world[par] @ local[level]
        )
    return world, np.einsum("nij,nj->ni", world[:, :3, :3], model.axes)  # Rot(a, θ) leaves a fixed: a = R a


def _frame_last(world, axes):
    """One configuration's frames and axes in the frame-last layout (W, P, A) of :func:`world_poses`."""
    return world[:, :3, :3].transpose(0, 2, 1)[..., None], world[:, :3, 3, None], axes[..., None]


def forward_kinematics(model: HandModel, theta: ArrayLike, root: ArrayLike | None = None) -> np.ndarray:
    """World poses of all links, ``T_world_link``.

    theta ``(n,)`` or ``(T, n)``; root ``T_world_root`` ``(4, 4)`` or ``(T, 4, 4)`` (identity if None)
    -> ``(n, 4, 4)`` or ``(T, n, 4, 4)``.  One pass over the joints in index order, vectorised over
    frames: ``T_world_link_i = T_world_link_parent @ offsets[i] @ Rot(axes[i], θ_i)``.
    """
    theta, single = _batch_theta(model, theta)
    W, P, _ = world_poses(model, theta, _batch_root(root, theta.shape[0]))
    out = _frames(W, P)
    return out[0] if single else out


def _frames(W, P):
    """T_world_link (T, n, 4, 4) from the frame-last layout of :func:`world_poses` (R[c, r] = W[r, c])."""
    n, _, _, T = W.shape
    out = np.empty((T, n, 4, 4))
    out[..., :3, :3] = W.transpose(3, 0, 2, 1)
    out[..., :3, 3] = P.transpose(2, 0, 1)
    out[..., 3, :3] = 0.0
    out[..., 3, 3] = 1.0
    return out


def spatial_jacobian(model: HandModel, theta: ArrayLike, root: ArrayLike | None = None) -> np.ndarray:
    """J: world-frame twist (ω, v) of link j per unit θ̇_j, v at the world origin.

    theta ``(n,)`` or ``(T, n)``; root as in :func:`forward_kinematics` -> ``(6, n)`` or ``(T, 6, n)``.
    Column j is ``(a_j, p_j × a_j)``; link i's twist is ``J S_i θ̇`` (see :func:`selection`).
    """
    theta, single = _batch_theta(model, theta)
    _, P, A = world_poses(model, theta, _batch_root(root, theta.shape[0]))
    J = np.concatenate([A, np.cross(P, A, axis=1)], axis=1).transpose(2, 1, 0)  # (T, 6, n)
    return J[0] if single else J


def selection(model: HandModel, link: int | str) -> np.ndarray:
    """S_i: the ``(n, n)`` diagonal 0/1 matrix selecting the joints from the root to link ``link``."""
    return np.diag(model.ancestors[model.index(link)].astype(float))


def point_jacobians(
    model: HandModel,
    theta: ArrayLike,
    links: ArrayLike,
    points: ArrayLike,
    root: ArrayLike | None = None,
    *,
    local: bool = False,
) -> np.ndarray:
    """J_i = Γ(r_i) J S_i (eq. 4) for N points on given links at once: ``ṙ_i = J_i θ̇``.

    theta ``(n,)`` or ``(T, n)``; links ``(N,)`` link indices or names; points ``(N, 3)`` or
    ``(T, N, 3)``, world coordinates, or link coordinates (fixed on the link) when ``local``;
    root as in :func:`forward_kinematics` -> ``(N, 3, n)`` or ``(T, N, 3, n)``.
    Column j is ``a_j × (r_i − p_j)`` for the ancestors j of link i, zero elsewhere.
    """
    theta_b, _ = _batch_theta(model, theta)
    T = theta_b.shape[0]
    N = len(np.atleast_1d(np.asarray(links, dtype=object)))
    points = np.asarray(points, dtype=float)
    if points.shape not in ((N, 3), (T, N, 3)):
        raise IcapError(f"points has shape {points.shape}, expected ({N}, 3) or ({T}, {N}, 3) for {N} links")
    return Pose(model, theta, root).jacobians(links, points, local=local)


def _point_jacobians(model, P, A, links, r):
    """J_i in the frame-last layout: P, A ``(n, 3, T)`` from :func:`world_poses`, links ``(N,)``,
    world points r ``(N, 3, T)`` -> ``(N, n, 3, T)``; only ancestor columns are non-zero."""
    kk, jj = np.nonzero(model.ancestors[links])  # (point, ancestor) pairs
    a, d = A[jj], r[kk] - P[jj]  # (pairs, 3, T)
    out = np.zeros((len(links), model.n, 3, r.shape[-1]))
    out[kk, jj, 0] = a[:, 1] * d[:, 2] - a[:, 2] * d[:, 1]  # a_j × (r_k − p_j)
    out[kk, jj, 1] = a[:, 2] * d[:, 0] - a[:, 0] * d[:, 2]
    out[kk, jj, 2] = a[:, 0] * d[:, 1] - a[:, 1] * d[:, 0]
    return out


def point_jacobian(
    model: HandModel, theta: ArrayLike, link: int | str, point: ArrayLike, root: ArrayLike | None = None
) -> np.ndarray:
    """J_i = Γ(r) J S_i (eq. 4): ``ṙ = J_i θ̇`` for a point r fixed on link ``link``.

    theta ``(n,)`` or ``(T, n)``; link an index or name; point ``(3,)`` or ``(T, 3)`` in world
    coordinates (the point's current position); root as in :func:`forward_kinematics`
    -> ``(3, n)`` or ``(T, 3, n)``.
    """
    point = np.asarray(point, dtype=float)
    if point.shape[-1:] != (3,) or point.ndim > 2:
        raise IcapError(f"point has shape {point.shape}, expected (3,) or (T, 3)")
    return point_jacobians(model, theta, [link], point[..., None, :], root)[..., 0, :, :]


class Pose:
    """One forward pass, kept for the Jacobians asked of it afterwards: FK and point Jacobians of the
    same configurations in one pass over the joints.

    theta ``(n,)`` or ``(T, n)``, root as in :func:`forward_kinematics`.  ``frames``: T_world_link,
    ``(n, 4, 4)`` or ``(T, n, 4, 4)``; ``jacobians(links, points, local=False)``: J_i (eq. 4) for
    points on the given links, world coordinates (or link coordinates with ``local``), ``(N, 3)`` or
    ``(T, N, 3)`` -> ``(N, 3, n)`` or ``(T, N, 3, n)``, without another forward pass.
    """

    def __init__(self, model, theta, root=None):
        theta, self._single = _batch_theta(model, theta)
        self.model = model
        self.theta = theta[0] if self._single else theta
        root = _batch_root(root, theta.shape[0])
        if self._single:  # the level pass of one configuration builds the frames themselves
            self.frames, axes = _world_poses_one(model, theta[0], None if root is None else root[0])
            self._W, self._P, self._A = _frame_last(self.frames, axes)
        else:
            self._W, self._P, self._A = world_poses(model, theta, root)
            self.frames = _frames(self._W, self._P)

    @property
    def axes(self) -> np.ndarray:
        """World hinge axes a_j as columns, ``(3, n)`` or ``(T, 3, n)``: the ω rows of the spatial
        Jacobian (eq. 2's J) without forming it."""
        A = self._A.transpose(2, 1, 0)
        return A[0] if self._single else A

    def joint_torques(self, links: ArrayLike, points: ArrayLike, forces: ArrayLike) -> np.ndarray:
        """τ = Σ_i J_iᵀ f_i: the joint torques of forces f_i (N, 3) applied at points (N, 3) on links
        (N,), both world, for a one-configuration Pose -> (n,).  Column j of J_i is a_j × (r_i − p_j),
        so τ_j = Σ_i a_j · ((r_i − p_j) × f_i) over the points whose link has j on its path to the root:
        the same as ``einsum("kin,ki->n", jacobians(links, points), forces)`` without forming J."""
        if not self._single:
            raise IcapError("joint_torques: this Pose holds several configurations; use jacobians()")
        kk, jj = np.nonzero(self.model.ancestors[links])  # (point, ancestor) pairs
        P, A = self._P[..., 0], self._A[..., 0]  # (n, 3) joint points and axes
        moment = cross(np.asarray(points, float)[kk] - P[jj], np.asarray(forces, float)[kk])
        return np.bincount(jj, weights=np.einsum("ki,ki->k", A[jj], moment), minlength=self.model.n)

    def jacobians(self, links: ArrayLike, points: ArrayLike, local: bool = False) -> np.ndarray:
        if isinstance(links, np.ndarray) and links.dtype.kind in "iu":
            links = links.astype(np.int64, copy=False)  # indices already
            if links.size and (links.min() < 0 or links.max() >= self.model.n):
                raise IcapError(
                    f"link index {links.min() if links.min() < 0 else links.max()} outside 0..{self.model.n - 1}"
                )
        else:
            links = np.array([self.model.index(l) for l in np.atleast_1d(np.asarray(links, dtype=object))], np.int64)
        T = self._P.shape[-1]
        r = np.broadcast_to(np.asarray(points, dtype=float), (T, len(links), 3)).transpose(1, 2, 0)
        if local:
            r = np.einsum("krct,krt->kct", self._W[links], r) + self._P[links]
        J = _point_jacobians(self.model, self._P, self._A, links, r).transpose(3, 0, 2, 1)
        return J[0] if self._single else J


def effective_compliance(jacobians: ArrayLike, compliance: ArrayLike) -> np.ndarray:
    """G = J C Jᵀ (eq. 5, 6) for N contacts: ``Δu = G Δf`` with Δu, Δf stacked per contact.

    jacobians ``(..., N, 3, n)`` (point Jacobians J_i, e.g. from :func:`point_jacobians`);
    compliance ``(..., n)`` diagonal or ``(..., n, n)`` full, rad/(N·m), with the same batch axes
    as ``jacobians`` (told apart by their number) -> ``(..., 3N, 3N)``.
    Symmetric positive semi-definite when C is; blocks couple contacts that share joints.
    """
    Jq = np.asarray(jacobians, dtype=float)
    C = np.asarray(compliance, dtype=float)
    n = Jq.shape[-1]
    Jst = Jq.reshape(Jq.shape[:-3] + (-1, n))  # (..., 3N, n): J = (J_1; ...; J_N)
    Jt = np.swapaxes(Jst, -1, -2)
    if C.ndim == Jq.ndim - 2 and C.shape[-1] == n:
        CJt = C[..., :, None] * Jt  # diag(C) Jᵀ
    elif C.ndim == Jq.ndim - 1 and C.shape[-2:] == (n, n):
        CJt = C @ Jt
    else:
        raise IcapError(
            f"compliance has shape {C.shape}; with jacobians {Jq.shape} expected "
            f"{Jq.shape[:-3] + (n,)} (diagonal) or {Jq.shape[:-3] + (n, n)}"
        )
    return Jst @ CJt
