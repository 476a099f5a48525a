"""Compliance without a force sensor: a per-joint prior C(firmness), and θr = θ (notes §3.5, eq. 1).

Without measured contact torque τ, eq. 1 (θ = θr + C τ) gives no information on C, and a hand animation
(keyframed, from a glove, from markers) is taken as the reference itself, θr = θ: the motion the hand
would make in the air.  C(t) then comes from this prior, scaled by a firmness φ(t) in [0, 1] that the
animator keys (0 relaxed … 1 firm), and optional per-finger scales.

Stiffness of joint j (N·m/rad), its compliance C_j = 1 / k_j (rad/(N·m)):

    k_j(φ) = k_mcp · w_j · (1 + (R − 1) φ)                                        (P1)
    C_j(φ, t) = s_finger(j) / k_j(φ(t))                                           (P2)

* ``k_mcp = 0.04 N·m/rad`` (:data:`RELAXED_MCP_STIFFNESS`): passive flexion stiffness of the index
  MCP joint of healthy subjects, 0.033–0.047 N·m/rad measured by a standard device (four subjects,
  H1–H4; PMC7775510, Table 2: "Summarization of MCP joint stiffness characteristic").  That is the
  relaxed end, φ = 0.
* ``(1 + (R − 1) φ)``: grip stiffness rises linearly with grip force (Höppner, McIntyre, van der Smagt
  2013, "Task dependency of grip stiffness", PLOS ONE 8(12) e80889, doi:10.1371/journal.pone.0080889),
  so φ is read as the fraction of a firm grip's force and stiffness is linear in it.
* ASSUMPTION, the firm end: ``R = 20`` (:data:`FIRM_RATIO`), so a firm hand's index MCP is
  0.8 N·m/rad (C ≈ 1.25 rad/(N·m)); not a measured value, chosen so that a firm grip is an order of
  magnitude stiffer than the passive joint, as the active-stiffness literature reports in range.
* ASSUMPTION, the joint proportions ``w_j`` (:data:`JOINT_WEIGHTS`, relative to the index MCP): PIP
  0.5, DIP 0.25, MCP abduction 1, thumb CMC 2 (both axes), thumb MCP 1, thumb IP 0.5, ring/little
  CMC 4, wrist (flexion, deviation) 10.  Distal joints are smaller and softer, proximal ones larger and
  stiffer; these are judgement, not data.
* ``s_finger`` (``finger_scale``): multiplies a finger's compliance (thumb, index, middle, ring,
  little, palm for the wrist), 1 by default.

Joints are classified by name (bone part ``<finger>_<phalanx>``, then the DOF after the dot) as in
:func:`solver.default_hand`; a joint whose name is not recognised gets the index MCP's value and an
issue naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .errors import IcapError
from .kinematics import HandModel
from .trajectory import InteractionTrajectory

__all__ = [
    "RELAXED_MCP_STIFFNESS",
    "FIRM_RATIO",
    "JOINT_WEIGHTS",
    "FINGERS",
    "PRIOR_NOTE",
    "PriorCompliance",
    "prior_stiffness",
    "prior_compliance",
    "interaction_from_prior",
]

RELAXED_MCP_STIFFNESS = 0.04  # N·m/rad, passive index MCP flexion (PMC7775510, Table 2, healthy H1–H4)
FIRM_RATIO = 20.0  # ASSUMPTION: firm stiffness / relaxed stiffness (linear in between, Höppner et al. 2013)
FINGERS = ("thumb", "index", "middle", "ring", "little", "palm")

# ASSUMPTION: stiffness relative to the index MCP flexion, by joint kind (see the module docstring).
JOINT_WEIGHTS = {
    "mcp": 1.0,
    "mcp_abd": 1.0,
    "pip": 0.5,
    "dip": 0.25,
    "thumb_cmc": 2.0,
    "thumb_mcp": 1.0,
    "thumb_ip": 0.5,
    "cmc": 4.0,
    "wrist": 10.0,
}

PRIOR_NOTE = (
    "no force sensor: compliance from the prior (index MCP 0.04 N·m/rad relaxed, PMC7775510; "
    "stiffness linear in firmness up to 20x, Höppner et al. 2013), reference θr = θ"
)

_KINDS = {
    ("thumb", "metacarpal"): "thumb_cmc",
    ("thumb", "proximal"): "thumb_mcp",
    ("thumb", "distal"): "thumb_ip",
    ("palm", ""): "wrist",
}
_PHALANX = {"metacarpal": "cmc", "proximal": "mcp", "middle": "pip", "distal": "dip"}


def _joint_kind(name):
    """(finger, kind) of a joint name such as "index_proximal.flex", or (None, None)."""
    bone, _, dof = name.partition(".")
    finger, _, phalanx = bone.partition("_")
    if finger not in FINGERS:
        return None, None
    kind = _KINDS.get((finger, phalanx)) or (None if finger in ("thumb", "palm") else _PHALANX.get(phalanx))
    if kind == "mcp" and dof == "abd":
        kind = "mcp_abd"
    return (finger, kind) if kind else (None, None)


@dataclass
class PriorCompliance:
    """The prior for one model: per joint (n,) its finger name (or "" when unrecognised), relaxed
    stiffness ``k_relaxed`` (N·m/rad, P1 at φ = 0) and finger scale; issues (list of str)."""

    fingers: list
    k_relaxed: np.ndarray
    scale: np.ndarray
    issues: list = field(default_factory=list)

    def compliance(self, firmness) -> np.ndarray:
        """C (n,) for a scalar firmness or (T, n) for a (T,) curve, rad/(N·m) (P2)."""
        phi = np.asarray(firmness, float)
        k = self.k_relaxed * (1.0 + (FIRM_RATIO - 1.0) * phi[..., None])
        return self.scale / k


def prior_stiffness(model: HandModel, finger_scale: dict | None = None) -> PriorCompliance:
    """The prior's relaxed stiffness per joint of ``model`` and its finger scales (module docstring).
    finger_scale: {finger: factor > 0} multiplying that finger's compliance; IcapError on an unknown
    finger or a factor <= 0."""
    finger_scale = dict(finger_scale or {})
    for f, s in finger_scale.items():
        if f not in FINGERS:
            raise IcapError(f"finger_scale: unknown finger {f!r} (one of {', '.join(FINGERS)})")
        if not np.isfinite(s) or s <= 0:
            raise IcapError(f"finger_scale[{f!r}] = {s!r}: must be a number > 0")
    fingers, k, scale, unknown = [], [], [], []
    for name in model.names:
        finger, kind = _joint_kind(name)
        if kind is None:
            unknown.append(name)
        fingers.append(finger or "")
        k.append(RELAXED_MCP_STIFFNESS * JOINT_WEIGHTS.get(kind, 1.0))
        scale.append(float(finger_scale.get(finger, 1.0)))
    issues = []
    if unknown:
        issues.append(f"prior: joints {', '.join(unknown)} not recognised by name: given the index MCP's stiffness")
    return PriorCompliance(fingers, np.array(k), np.array(scale), issues)


def _firmness(firmness, T):
    phi = np.asarray(firmness, float)
    if phi.ndim == 0:
        phi = np.full(T, float(phi))
    if phi.shape != (T,):
        raise IcapError(f"firmness has shape {phi.shape}: expected a number or ({T},), one per frame")
    if not np.all(np.isfinite(phi)) or phi.min() < 0 or phi.max() > 1:
        raise IcapError(f"firmness must lie in [0, 1] (0 relaxed, 1 firm); got {np.nanmin(phi):g}..{np.nanmax(phi):g}")
    return phi


def prior_compliance(model: HandModel, firmness: ArrayLike = 0.5, finger_scale: dict | None = None) -> np.ndarray:
    """C (n,) rad/(N·m) for a scalar firmness, or (T, n) for a (T,) firmness curve (P1, P2)."""
    phi = np.asarray(firmness, float)
    p = prior_stiffness(model, finger_scale)
    return p.compliance(_firmness(phi, 1)[0] if phi.ndim == 0 else _firmness(phi, len(phi)))


def interaction_from_prior(
    model: HandModel,
    times: ArrayLike,
    theta: ArrayLike,
    firmness: ArrayLike = 0.5,
    root: ArrayLike | None = None,
    finger_scale: dict | None = None,
) -> InteractionTrajectory:
    """An interaction trajectory without a sensor: θr = θ (no measured torque, eq. 1 with τ = 0) and C(t)
    from the prior (P1, P2) at ``firmness`` (a number or a (T,) curve in [0, 1]).

    times (T,) s; theta (T, n) rad; root (T, 4, 4) T_world_root or None; finger_scale {finger: factor}.
    -> :class:`InteractionTrajectory` with no events, its issues saying plainly that the prior is used.
    IcapError on mismatched shapes or a firmness outside [0, 1]."""
    times = np.asarray(times, float)
    theta = np.asarray(theta, float)
    T = len(times)
    if theta.shape != (T, model.n):
        raise IcapError(f"theta has shape {theta.shape}: expected ({T}, {model.n}) for the hand's {model.n} joints")
    phi = _firmness(firmness, T)
    p = prior_stiffness(model, finger_scale)
    note = f"{PRIOR_NOTE}; firmness {phi.min():.2f}..{phi.max():.2f}"
    return InteractionTrajectory(
        times=times,
        theta_r=theta.copy(),
        compliance=p.compliance(phi),
        root=None if root is None else np.broadcast_to(np.asarray(root, float), (T, 4, 4)).copy(),
        events=[],
        issues=[note] + p.issues,
    )
