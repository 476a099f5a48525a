"""A HandModel from an animator's own hand rig: its bones' rest frames and a bone map (no Blender here).

Input, per *canonical bone* (the bone part of the default hand's joint names: ``palm``,
``thumb_metacarpal``, ``index_proximal`` ... ``little_distal``; ``ring_metacarpal`` and
``little_metacarpal`` are optional): its rest link frame ``F_b`` (4, 4) in armature coordinates, x along
the bone from head to tail (a Blender bone matrix times ``T_FIXᵀ``), and its length (m).

The model has the default hand's joint names and tree (minus the optional bones the rig lacks), so the
default marker set and the captures made for the default hand resolve on it.  Its root frame is the
armature's; link b's frame at θ = 0 is ``F_b``, so that ``offsets[first hinge of b] = F_pᵀ·F_b`` with p
the parent bone (``F_p`` = identity for the palm).  Hinge axes (armature coordinates, then in F_b):

* palm frame (distal x from the wrist to the middle knuckle, radial r = index − little knuckle, dorsal
  z = x × r, y = z × x): wrist flexion about y, deviation about z;
* fingers: flexion about ``y = z_palm × x_bone`` (or the chain's curl-plane normal ``Σ dᵢ × dᵢ₊₁`` when
  the rest pose is bent), abduction at the knuckle about ``x × y``; positive flexion curls to the palm;
* thumb: the default hand's thumb-base frame rule (its flexion axis as fixed coefficients on the palm
  normal projected off the bone and that normal's cross with the bone), two DOF at the base;
* every axis within 15° of the bone's own X or Z (its roll) is snapped onto it.

A left hand is computed as the mirror image of a right hand (armature x negated), and its axes mapped
back as pseudovectors, ``a = −M a_m`` (as :func:`solver.glove.mirror_hand`): the same θ gives the
mirrored pose and the default limits hold for both sides.  Limits: the default hand's, or given per
joint (from Limit Rotation constraints).  Proxies: spheres along each bone at the default hand's radii
scaled by the hand's size, or given radii per bone (from the skin).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .errors import IcapError
from .hand import HAND_LENGTH, default_hand
from .kinematics import HandModel, Sphere, forward_kinematics
from .markerset import MarkerSet
from .side import mirrored_take, model_side

__all__ = [
    "handedness",
    "CANONICAL_BONES",
    "OPTIONAL_BONES",
    "BoneRest",
    "RigModel",
    "Binding",
    "build_rig_model",
    "default_rest",
    "adapt_marker_set",
    "attach_binding",
    "carry_over",
]

FINGERS = ("index", "middle", "ring", "little")
CANONICAL_BONES = (
    "palm",
    "thumb_metacarpal",
    "thumb_proximal",
    "thumb_distal",
    *(f"{f}_{s}" for f in FINGERS for s in ("proximal", "middle", "distal")),
)
OPTIONAL_BONES = ("ring_metacarpal", "little_metacarpal")
SNAP_COS = np.cos(np.radians(15.0))
MIRROR_X = np.diag([-1.0, 1.0, 1.0])
# the default hand's radii (m) at HAND_LENGTH: proximal, middle, distal phalanx; thumb mc, pp, dp
_RADII = {
    "thumb": (0.012, 0.0100, 0.0090),
    "index": (0.0095, 0.0085, 0.0075),
    "middle": (0.0100, 0.0090, 0.0078),
    "ring": (0.0093, 0.0083, 0.0073),
    "little": (0.0083, 0.0073, 0.0065),
}


@dataclass
class BoneRest:
    """frames {canonical bone: (4, 4) F_b, armature coords, x along the bone}; lengths {bone: m};
    bone_axes {bone: (3, 3) the rig bone's own X, Y, Z as columns} (for the roll snap; default F_b's)."""

    frames: dict
    lengths: dict
    bone_axes: dict = field(default_factory=dict)


@dataclass
class RigModel:
    """model (HandModel, armature root frame); canon {link index: (3, 3)} the canonical basis (distal,
    radial, dorsal; det −1 on a left hand) of each link in armature coords; root_canon (4, 4) the
    palm's canonical frame at the wrist; scale: hand length / the default hand's; issues."""

    model: HandModel
    canon: dict
    root_canon: np.ndarray
    scale: float
    side: str
    issues: list = field(default_factory=list)


def _unit(v):
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise IcapError("degenerate rest pose: two bones that define a hand axis coincide")
    return v / n


def _perp(v, x):
    return _unit(v - (v @ x) * x)


def _head(rest, b):
    return rest.frames[b][:3, 3]


def _tip(rest, b):
    return rest.frames[b][:3, 3] + rest.lengths[b] * rest.frames[b][:3, 0]


def _mirrored(rest):
    M = np.eye(4)
    M[:3, :3] = MIRROR_X
    # a mirrored frame keeps x along the (mirrored) bone; its y flips so that it stays proper
    fix = np.diag([1.0, -1.0, 1.0, 1.0])
    return BoneRest({b: M @ F @ fix for b, F in rest.frames.items()}, dict(rest.lengths))


def _palm_frame(rest):
    x = _unit(_head(rest, "middle_proximal") - _head(rest, "palm"))
    r = _head(rest, "index_proximal") - _head(rest, "little_proximal")
    z = _perp(np.cross(x, r), x)
    return np.column_stack([x, np.cross(z, x), z])


def _flex_axis(rest, bone, chain, y0):
    """The flexion axis of ``bone``: y0 ⊥ the bone, or the chain's curl-plane normal when it is bent."""
    x = rest.frames[bone][:3, 0]
    d = [rest.frames[b][:3, 0] for b in chain]
    n = sum((np.cross(a, b) for a, b in zip(d, d[1:])), np.zeros(3))
    n = n - (n @ x) * x
    y0 = _perp(y0, x)
    if np.linalg.norm(n) > 0.1 and n @ y0 > 0.5 * np.linalg.norm(n):
        return _unit(n)
    return y0


def _thumb_rule():
    """(a, b): the default thumb's flexion axis as a·u + b·w, u = palm normal off the bone, w = x × u."""
    hand = default_hand()
    F = forward_kinematics(hand, np.zeros(hand.n))
    x = F[hand.index("thumb_metacarpal.flex"), :3, 0]
    y = F[hand.index("thumb_metacarpal.flex"), :3, 1]
    u = _perp(F[hand.index("palm.dev"), :3, 2], x)
    w = np.cross(x, u)
    return float(y @ u), float(y @ w)


def _canonical_axes(rest):
    """{bone: (3, 3) canonical basis (x along the bone, y flexion, z = x × y)} on a right hand's rest."""
    P = _palm_frame(rest)
    out = {"palm": P}
    a, b = _thumb_rule()
    thumb = ("thumb_metacarpal", "thumb_proximal", "thumb_distal")
    for bone in thumb:
        x = rest.frames[bone][:3, 0]
        u = _perp(P[:, 2], x)
        y = _flex_axis(rest, bone, thumb, a * u + b * np.cross(x, u))
        out[bone] = np.column_stack([x, y, np.cross(x, y)])
    for f in FINGERS:
        chain = [f"{f}_{s}" for s in ("proximal", "middle", "distal")]
        bones = ([f"{f}_metacarpal"] if f"{f}_metacarpal" in rest.frames else []) + chain
        for bone in bones:
            x = rest.frames[bone][:3, 0]
            y = _flex_axis(rest, bone, chain if bone in chain else [bone], np.cross(P[:, 2], x))
            out[bone] = np.column_stack([x, y, np.cross(x, y)])
    return out


def _snap(axis, bone_axes):
    """``axis`` onto the rig bone's own ±X or ±Z when within 15° of it (the rigger's roll)."""
    if bone_axes is None:
        return axis
    for k in (0, 2):
        c = float(axis @ bone_axes[:, k])
        if abs(c) >= SNAP_COS:
            return np.sign(c) * bone_axes[:, k]
    return axis


def _joints(present):
    """[(joint name, canonical bone, parent bone or None, axis key)] in the default hand's order."""
    J = [
        ("palm.flex", "palm", None, "y"),
        ("palm.dev", "palm", None, "z"),
        ("thumb_metacarpal.abd", "thumb_metacarpal", "palm", "z"),
        ("thumb_metacarpal.flex", "thumb_metacarpal", "palm", "y"),
        ("thumb_proximal.flex", "thumb_proximal", "thumb_metacarpal", "y"),
        ("thumb_distal.flex", "thumb_distal", "thumb_proximal", "y"),
    ]
    for f in FINGERS:
        parent = "palm"
        if f"{f}_metacarpal" in present:
            J.append((f"{f}_metacarpal.flex", f"{f}_metacarpal", "palm", "mc"))
            parent = f"{f}_metacarpal"
        J += [
            (f"{f}_proximal.abd", f"{f}_proximal", parent, "z"),
            (f"{f}_proximal.flex", f"{f}_proximal", parent, "y"),
            (f"{f}_middle.flex", f"{f}_middle", f"{f}_proximal", "y"),
            (f"{f}_distal.flex", f"{f}_distal", f"{f}_middle", "y"),
        ]
    return J


def _axis(C, key):
    if key == "mc":  # the default hand's oblique palm-arch axis (0.25, 1, 0) in the metacarpal's frame
        return _unit(0.25 * C[:, 0] + C[:, 1])
    return C[:, {"x": 0, "y": 1, "z": 2}[key]]


def _canon(rest, side):
    """{bone: (3, 3)} canonical bases of the rig (left: the mirror of the mirrored right hand's) and
    {bone: (3, 3)} hinge-axis bases (left: −M times the right hand's, pseudovectors)."""
    if side == "R":
        C = _canonical_axes(rest)
        return C, C
    Cm = _canonical_axes(_mirrored(rest))
    return {b: MIRROR_X @ c for b, c in Cm.items()}, {b: -MIRROR_X @ c for b, c in Cm.items()}


def hand_length(rest):
    """Wrist (palm head) to the middle fingertip (m)."""
    return float(np.linalg.norm(_tip(rest, "middle_distal") - _head(rest, "palm")))


def _orthonormal(rest):
    """The rest frames made exactly orthonormal (x kept; Blender stores bone matrices in float32)."""
    frames = {}
    for b, F in rest.frames.items():
        x = _unit(F[:3, 0])
        y = _perp(F[:3, 1], x)
        G = np.eye(4)
        G[:3, :3], G[:3, 3] = np.column_stack([x, y, np.cross(x, y)]), F[:3, 3]
        frames[b] = G
    return BoneRest(frames, dict(rest.lengths), dict(rest.bone_axes))


def handedness(rest):
    """('R' or 'L', h) from the rest geometry alone: the thumb lies on the palm side, so with x distal
    (wrist to middle knuckle) and r radial (little to index knuckle), h = (thumb tip − wrist)·(x × r) / |…|
    is negative on a right hand and positive on a left one; |h| small (a thumb flat in the palm's plane)
    means the geometry cannot tell."""
    x = _unit(_head(rest, "middle_proximal") - _head(rest, "palm"))
    n = _unit(np.cross(x, _head(rest, "index_proximal") - _head(rest, "little_proximal")))
    h = float(_unit(_tip(rest, "thumb_distal") - _head(rest, "palm")) @ n)
    return ("R" if h < 0 else "L"), h


def _check_rest(rest, side):
    if side not in ("R", "L"):
        raise IcapError(f"side must be 'R' or 'L', not {side!r}")
    missing = [b for b in CANONICAL_BONES if b not in rest.frames]
    if missing:
        raise IcapError(f"the rest pose lacks the hand bones {', '.join(missing)}")
    short = [b for b in rest.frames if not rest.lengths.get(b, 0.0) > 1e-6]
    if short:
        raise IcapError(f"bones of zero length: {', '.join(short)}")


def _spheres(link, F, dorsal, length, radius, distal, n_min=2, reach=None):
    """Spheres along a bone (link frame): on a distal bone the last one reaches the tip (or ``reach``,
    where the skin ends along the bone); centres a little palmar of the bone axis (``dorsal``: the
    dorsal direction in armature coords)."""
    k = max(n_min, int(round(length / radius)))
    end = length - 0.35 * radius if reach is None else max(reach - radius, 0.3 * length)
    xs = np.linspace(0.3 * length, end, k) if distal else (np.arange(k) + 0.5) * length / k
    z = F[:3, :3].T @ dorsal
    return [Sphere(link, tuple(float(v) for v in (x * np.array([1.0, 0, 0]) - 0.15 * radius * z)), radius) for x in xs]


def _proxies(model, rest, canon, s, radii, reach):
    """Sphere proxies: a grid on the palm and spheres along every phalanx (radii: {bone: r} overrides;
    reach: {distal bone: where its skin ends along it})."""
    radii, reach = radii or {}, reach or {}
    out = []
    Fp, Cp = rest.frames["palm"], canon["palm"]
    palm = model.index("palm.dev")
    for x in (0.025, 0.045, 0.065):
        for y in (0.018, 0.004, -0.010, -0.024):
            c = Fp[:3, :3].T @ (Cp @ (np.array([x, y, -0.004]) * s))
            out.append(Sphere(palm, tuple(float(v) for v in c), radii.get("palm", 0.012 * s)))
    for f, segs in [("thumb", ("metacarpal", "proximal", "distal"))] + [
        (f, ("proximal", "middle", "distal")) for f in FINGERS
    ]:
        for k, seg in enumerate(segs):
            bone = f"{f}_{seg}"
            link = model.index(f"{bone}.flex")
            r = radii.get(bone, _RADII[f][k] * s)
            out += _spheres(
                link,
                rest.frames[bone],
                canon[bone][:, 2],
                rest.lengths[bone],
                r,
                seg == "distal",
                n_min=1 if bone == "thumb_metacarpal" else 2,
                reach=reach.get(bone),
            )
    return out


def build_rig_model(rest: BoneRest, side: str, limits=None, radii=None, reach=None) -> RigModel:
    """The HandModel of a rig from its rest pose (see the module docstring).

    rest: BoneRest by canonical bone; side 'R' or 'L'; limits {joint name: (lo, hi) rad} overriding the
    default hand's; radii {canonical bone: proxy radius (m)} overriding the scaled defaults; reach
    {distal bone: how far along it (m) the skin goes}, where its last sphere ends.
    IcapError naming the bones when a required one is missing or has no length.
    """
    _check_rest(rest, side)
    rest = _orthonormal(rest)
    canon, hinge = _canon(rest, side)
    default = default_hand()
    names, parents, offsets, axes, lims = [], [], [], [], []
    limits = limits or {}
    for name, bone, parent, key in _joints(rest.frames):
        F = rest.frames[bone]
        first = not names or names[-1].split(".")[0] != bone
        if first:
            Fp = np.eye(4) if parent is None else rest.frames[parent]
            offsets.append(np.linalg.solve(Fp, F))
            parents.append(-1 if parent is None else max(i for i, n in enumerate(names) if n.split(".")[0] == parent))
        else:
            offsets.append(np.eye(4))
            parents.append(len(names) - 1)
        a = _snap(_axis(hinge[bone], key), rest.bone_axes.get(bone))
        axes.append(F[:3, :3].T @ a)
        lims.append(limits.get(name, default.limits[default.index(name)]))
        names.append(name)
    bare = HandModel(names, parents, np.array(offsets), np.array(axes), limits=np.array(lims, float))
    s = hand_length(rest) / HAND_LENGTH
    model = HandModel(
        names,
        parents,
        np.array(offsets),
        np.array(axes),
        proxies=_proxies(bare, rest, canon, s, radii, reach),
        limits=np.array(lims, float),
    )
    link_canon = {i: canon[n.split(".")[0]] for i, n in enumerate(names)}
    root = np.eye(4)
    root[:3, :3], root[:3, 3] = canon["palm"], _head(rest, "palm")
    return RigModel(model, link_canon, root, s, side)


def default_rest(model=None) -> BoneRest:
    """The rest pose of the default hand (or a model with its joint names) as BoneRest: each bone's
    first-hinge frame at θ = 0, its length to its child bone's head (a distal bone's: its farthest
    proxy), its Blender bone axes ``F · R_FIX`` (bone X = −link y, Y = link x, Z = link z)."""
    model = default_hand() if model is None else model
    Fk = forward_kinematics(model, np.zeros(model.n))
    first = {}
    for i, n in enumerate(model.names):
        first.setdefault(n.split(".")[0], i)
    frames = {b: Fk[i] for b, i in first.items()}
    lengths = {}
    for b, i in first.items():
        kids = [
            first[c]
            for c in first
            if model.parents[first[c]] >= 0 and model.names[model.parents[first[c]]].split(".")[0] == b and c != b
        ]
        if kids:
            lengths[b] = float(min(np.linalg.norm(Fk[k, :3, 3] - Fk[i, :3, 3]) for k in kids))
        else:
            ext = [np.linalg.norm(s.center) + s.radius for s in model.proxies if model.names[s.link].split(".")[0] == b]
            lengths[b] = float(max(ext)) if ext else 0.02
    R_FIX = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return BoneRest(frames, lengths, {b: F[:3, :3] @ R_FIX for b, F in frames.items()})


@dataclass
class Binding:
    """What ties a HandModel to a rig (stored on the armature as JSON): bone_map {canonical bone: rig
    bone}, canon (n, 3, 3) each link's canonical basis in armature coords, root_canon (4, 4), scale
    (hand length / the default hand's), side, preset."""

    bone_map: dict
    canon: np.ndarray
    root_canon: np.ndarray
    scale: float
    side: str
    preset: str = "CUSTOM"

    @classmethod
    def of(cls, rig: RigModel, bone_map, preset="CUSTOM"):
        canon = np.array([rig.canon[i] for i in range(rig.model.n)])
        return cls(dict(bone_map), canon, np.asarray(rig.root_canon), float(rig.scale), rig.side, preset)

    def to_json(self) -> str:
        return json.dumps(
            {
                "bone_map": self.bone_map,
                "canon": self.canon.tolist(),
                "root_canon": self.root_canon.tolist(),
                "scale": self.scale,
                "side": self.side,
                "preset": self.preset,
            }
        )

    @classmethod
    def from_json(cls, text, source="binding"):
        try:
            d = json.loads(text)
            return cls(
                dict(d["bone_map"]),
                np.array(d["canon"], float).reshape(-1, 3, 3),
                np.array(d["root_canon"], float).reshape(4, 4),
                float(d["scale"]),
                str(d["side"]),
                str(d.get("preset", "CUSTOM")),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise IcapError(f"{source}: the stored rig binding is incomplete ({e}): bind the armature again") from None


def attach_binding(model: HandModel, binding: Binding) -> HandModel:
    """Give ``model`` its rig binding: ``model.bone_map`` (canonical bone -> rig bone, read by the
    add-on's bone layout) and ``model.binding``.  Returns the model."""
    if len(binding.canon) != model.n:
        raise IcapError(f"the stored rig binding has {len(binding.canon)} links, the hand {model.n}: bind again")
    model.bone_map = dict(binding.bone_map)
    model.binding = binding
    return model


def _source_canon(source):
    """Canonical bases per link and the root's canonical frame of a right hand with the default names."""
    rest = default_rest(source)
    C = _canonical_axes(rest)
    root = np.eye(4)
    root[:3, :3] = C["palm"]
    return {i: C[n.split(".")[0]] for i, n in enumerate(source.names)}, root, hand_length(rest)


def adapt_marker_set(marker_set: MarkerSet, source: HandModel, target: HandModel, binding: Binding) -> MarkerSet:
    """A marker set made for ``source`` (the default hand, or one with its names) carried onto a bound
    rig's ``target``: each marker keeps its coordinates in its link's canonical (distal, radial, dorsal)
    basis, scaled by the hands' size ratio, on the same link, or the nearest ancestor the rig has.
    A left rig gets the mirror image of a right-hand marker layout (its canonical basis has det −1)."""
    Cs, root_s, L_s = _source_canon(source)
    Fs = forward_kinematics(source, np.zeros(source.n))
    Ft = forward_kinematics(target, np.zeros(target.n))
    k = binding.scale * HAND_LENGTH / L_s
    offsets, links = [], []
    for link, o in zip(marker_set.links, marker_set.offsets):
        p = o if link < 0 else Fs[link, :3, :3] @ o + Fs[link, :3, 3]
        t = link
        while t >= 0 and source.names[t] not in target.names:
            t = int(source.parents[t])
        if t < 0:
            q = root_s[:3, :3].T @ (p - root_s[:3, 3])
            offsets.append(binding.root_canon[:3, :3] @ (k * q) + binding.root_canon[:3, 3])
            links.append(-1)
            continue
        q = Cs[t].T @ (p - Fs[t, :3, 3])
        j = target.index(source.names[t])
        x = binding.canon[j] @ (k * q) + Ft[j, :3, 3]
        offsets.append(Ft[j, :3, :3].T @ (x - Ft[j, :3, 3]))
        links.append(j)
    return MarkerSet(marker_set.names, links, np.array(offsets))


MIRROR_Y4 = np.diag([1.0, -1.0, 1.0, 1.0])


def _link_canon_local(model, canon):
    """{link: (3, 3) the canonical basis in the link's own frame} at θ = 0."""
    F = forward_kinematics(model, np.zeros(model.n))
    return {i: F[i, :3, :3].T @ canon[i] for i in range(model.n)}


def _mapped_link(source, target, link):
    while link >= 0 and source.names[link] not in target.names:
        link = int(source.parents[link])
    return link


def retarget_take(take, source: HandModel, target: HandModel, binding: Binding):
    """A take solved on ``source`` (the default hand, or one with its names) played on a bound rig.

    θ is mapped by joint name (the same θ is the same pose, mirrored on a left rig); the rig's root
    follows the captured wrist: ``T_world_arm = W · T_world_root · S · R⁻¹`` with S, R the source's and
    the rig's canonical palm frames at the wrist and W the world mirror y -> −y on a left rig (identity
    on a right one), so a right-hand capture plays as its mirror image.  A take solved on a left hand
    (``source`` a :func:`solver.glove.mirror_hand` image: a left hand's markers or BVH) is first seen
    in the mirror (:func:`solver.side.mirrored_take`), so it plays as captured on a left rig.  Contact
    points keep their coordinates in their link's canonical basis, scaled by the hands' size ratio;
    forces (and marker positions) go through W.  Returns a new Take with the retargeting in its issues."""
    from dataclasses import replace

    if model_side(source) == "left":
        take, source = mirrored_take(take, source)

    from .compliance import ContactTrack

    Cs, root_s, L_s = _source_canon(source)
    W = MIRROR_Y4 if binding.side == "L" else np.eye(4)
    A = root_s @ np.linalg.inv(binding.root_canon)
    root = W @ take.ik.root @ A
    cols = [source.index(n) for n in target.names]
    theta = take.ik.theta[:, cols]
    k = binding.scale * HAND_LENGTH / L_s
    cs = _link_canon_local(source, Cs)
    ct = _link_canon_local(target, dict(enumerate(binding.canon)))
    Fs = forward_kinematics(source, take.ik.theta, take.ik.root)
    Ft = forward_kinematics(target, theta, root)
    tracks = []
    for t in take.tracks:
        src = _mapped_link(source, target, t.link)
        j = target.index(source.names[src])
        local = np.einsum("tji,tj->ti", Fs[:, src, :3, :3], t.points - Fs[:, src, :3, 3])
        q = local @ cs[src]  # canonical coordinates (T, 3)
        local_t = k * q @ ct[j].T
        points = np.einsum("tij,tj->ti", Ft[:, j, :3, :3], local_t) + Ft[:, j, :3, 3]
        tracks.append(ContactTrack(j, points, t.forces @ W[:3, :3].T, name=t.name))
    capture = replace(take.capture, markers=take.capture.markers @ W[:3, :3].T)
    issue = (
        f"retargeted from the capture's hand onto the {'left' if binding.side == 'L' else 'right'} rig "
        f"({binding.preset}, size ratio {k:.2f}{', mirrored' if binding.side == 'L' else ''})"
    )
    return replace(
        take,
        capture=capture,
        ik=replace(take.ik, theta=theta, root=root),
        tracks=tracks,
        issues=list(take.issues) + [issue],
    )


_PER_JOINT = ("estimate", "valid", "compliance", "source", "reason", "stderr", "torque_range", "interval")
_PER_JOINT_OPTIONAL = ("torque_noise", "snr", "angle_snr")


def carry_over(traj, source: HandModel, target: HandModel):
    """The interaction trajectory estimated on the capture's hand ``source`` (the lab subject's, solved
    on the default hand) carried onto a bound rig ``target``, joint by joint, instead of estimated again
    on the rig's retargeted data: θr (T, n) by joint name (the same θ is the same pose, mirrored on a
    left rig, see :func:`build_rig_model`), C (T, n) rad/(N·m) per joint unchanged, and every other
    per-joint array likewise (each event's, the contact torque used (T, n), the angle noise (n,): the
    source's values at the rig's joints).  Returns a new InteractionTrajectory (root as given).

    Why C is not scaled with the hand's size k (the rig's length over the capture's): C is a property
    of the joint, δθ = C τ (eq. 1), and τ = Jᵀ f with J's lever arms k times the source's.  Against a
    prop scaled with the hand, the deflection the contact needs, δθ = θ − θr, is an angle and so the
    same at any k; the LCP then finds the force f that gives it, f ∝ 1/(k·C).  Scaling C would only
    change the size of the contact forces (not the motion, nor static friction, whose cone is a ratio);
    keeping C keeps the estimate the animator sees and edits on the bones equal to the one measured,
    and a force-preserving rescale (C/k) stays available as Resimulate's compliance scale."""
    from dataclasses import replace

    missing = [n for n in target.names if n not in source.names]
    if missing:
        raise IcapError(f"carry_over: the capture's hand has no joints {', '.join(missing)}")
    cols = np.array([source.index(n) for n in target.names])
    events = []
    for e in traj.events:
        fields = {f: np.asarray(getattr(e, f))[cols] for f in _PER_JOINT}
        fields.update({f: np.asarray(getattr(e, f))[cols] for f in _PER_JOINT_OPTIONAL if getattr(e, f) is not None})
        events.append(replace(e, **fields))
    torque = None if traj.torque is None else np.asarray(traj.torque)[:, cols]
    noise = None if traj.noise is None else replace(traj.noise, angle=np.asarray(traj.noise.angle)[cols])
    return replace(
        traj,
        theta_r=traj.theta_r[:, cols],
        compliance=traj.compliance[:, cols],
        events=events,
        torque=torque,
        noise=noise,
    )
