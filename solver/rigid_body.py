"""Rigid bodies of the scene (notes §6.1 eq. 3, §7.1.2): static or dynamic, Newton–Euler, Euler steps.

A dynamic body moves its centre-of-mass frame ``T_world_com`` (axes of the body's own frame); its
spatial velocity φ = (ω, v) is in that frame, its spatial inertia ``M = diag(I_c, m I)``.  Eq. 3,
``w = M φ̇ − [φ]ᵀ M φ``, stepped explicitly:

    φ(k+1) = φ̄ + h M⁻¹ w(k+1),     φ̄ = φ(k) + h M⁻¹ ([φ(k)]ᵀ M φ(k) + w_ext)

and the pose by ``T_world_com ← T_world_com exp(h [φ(k+1)]^)``.  A point r (world) on the body then
moves by ``h Γ(r) Ad φ(k+1)``; with the contact wrench ``w = Adᵀ Γᵀ f_body`` that is the notes'
``U_φ f + u_φ`` with ``U_φ = −h² Γ Ad M⁻¹ Adᵀ Γᵀ`` (f the force on the hand, −f on the body) and
``u_φ = h Γ Ad φ̄``; :func:`mobility` gives ``Σ_b = h² Ad M⁻¹ Adᵀ`` so that ``U_φ = −Γ Σ_b Γᵀ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .contact import MeshQuery, check_mesh
from .errors import IcapError
from .spatial import adjoint, make_transform, spatial_cross, twist_exp

__all__ = ["Body", "BodyState", "spatial_inertia", "free_velocity", "mobility", "integrate", "mass_properties"]


def mass_properties(vertices: ArrayLike, faces: ArrayLike, density: float = 1000.0) -> tuple:
    """Mass, centre of mass (3,) and inertia about it (3, 3) of a closed mesh (trimesh's integrals)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not mesh.is_volume:
        raise IcapError("mass properties need a closed, consistently oriented mesh; give mass and inertia")
    mesh.density = density
    return float(mesh.mass), np.asarray(mesh.center_mass, float), np.asarray(mesh.moment_inertia, float)


@dataclass
class Body:
    """A scene body: a triangle mesh (vertices (V, 3), faces (F, 3) in the body frame) at ``pose``
    T_world_body: (4, 4) where it stands, or (T, 4, 4) a kinematic (animated) body's path, one pose per
    frame of the trajectory it is simulated with (it moves as given, pushing and dragging what it
    touches; only a static body can have a path).  ``dynamic`` bodies need mass (kg; default from the
    mesh at 1000 kg/m³) and inertia (3, 3) about the centre of mass ``com`` (body frame; default from
    the closed mesh).  ``friction`` overrides the scene's μ for contacts with this body; ``query``
    replaces the built-in nearest-point search (any object with ``nearest(points, max_distance)`` in the body frame)."""

    vertices: np.ndarray
    faces: np.ndarray
    pose: np.ndarray = None
    dynamic: bool = False
    mass: float = None
    inertia: np.ndarray = None
    com: np.ndarray = None
    friction: float = None
    name: str = ""
    query: object = None

    def __post_init__(self):
        label = self.name or "body"
        self.vertices, self.faces = check_mesh(self.vertices, self.faces, label)
        self.pose = np.eye(4) if self.pose is None else np.asarray(self.pose, float)
        if self.pose.shape[-2:] != (4, 4) or self.pose.ndim not in (2, 3) or not np.all(np.isfinite(self.pose)):
            raise IcapError(f"{label}: pose must be a finite (4, 4) transform or a (T, 4, 4) path")
        if self.pose.ndim == 3 and (self.dynamic or not len(self.pose)):
            raise IcapError(f"{label}: a (T, 4, 4) path needs a static (kinematic) body with T >= 1")
        if self.query is None:
            self.query = MeshQuery(self.vertices, self.faces, label)
        if self.friction is not None and not self.friction >= 0:
            raise IcapError(f"{label}: friction {self.friction} must be >= 0")
        if self.dynamic:
            if self.mass is None or self.inertia is None or self.com is None:
                m, c, I = mass_properties(self.vertices, self.faces)
                if self.mass is not None:
                    I = I * (self.mass / m)
                    m = self.mass
                self.mass = m if self.mass is None else self.mass
                self.com = c if self.com is None else np.asarray(self.com, float)
                self.inertia = I if self.inertia is None else np.asarray(self.inertia, float)
            self.mass = float(self.mass)
            if not self.mass > 0:
                raise IcapError(f"{label}: mass {self.mass} must be positive")
            self.inertia = np.asarray(self.inertia, float)
            if self.inertia.shape != (3, 3) or np.linalg.eigvalsh(0.5 * (self.inertia + self.inertia.T)).min() <= 0:
                raise IcapError(f"{label}: inertia must be a symmetric positive definite (3, 3) matrix")
            self.com = np.asarray(self.com, float)
        else:
            self.com = np.zeros(3) if self.com is None else np.asarray(self.com, float)

    @property
    def animated(self) -> bool:
        """Whether the body follows a (T, 4, 4) path."""
        return self.pose.ndim == 3

    def pose_at(self, frame: int) -> np.ndarray:
        """T_world_body (4, 4) at trajectory frame ``frame`` (the pose itself for a (4, 4) body)."""
        return self.pose[frame] if self.pose.ndim == 3 else self.pose

    @property
    def M(self):
        """(6, 6) spatial inertia about the centre of mass, angular first."""
        return spatial_inertia(self.mass, self.inertia)

    @property
    def vertex_spacing(self) -> float:
        """sqrt(surface area / vertex count) (m): the typical distance between the body's vertices.  A
        moving body touches static geometry at its vertices, so a static edge or corner narrower than
        this can cut into its faces unseen."""
        t = self.vertices[self.faces]
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
        return float(np.sqrt(area / len(self.vertices)))


@dataclass
class BodyState:
    """T_world_com (4, 4) and φ (6,) = (ω, v) in the centre-of-mass frame."""

    T_world_com: np.ndarray
    phi: np.ndarray

    @classmethod
    def initial(cls, body):
        return cls(body.pose_at(0) @ make_transform(p=body.com), np.zeros(6))

    def pose(self, body):
        """T_world_body of this state: T_world_com with its origin moved back by the centre of mass."""
        T = self.T_world_com.copy()
        T[:3, 3] -= T[:3, :3] @ body.com
        return T


def spatial_inertia(mass: float, inertia: ArrayLike) -> np.ndarray:
    """``diag(I_c, m I)``: (6, 6)."""
    M = np.zeros((6, 6))
    M[:3, :3] = inertia
    M[3:, 3:] = mass * np.eye(3)
    return M


def free_velocity(body: Body, state: BodyState, h: float, gravity: ArrayLike) -> np.ndarray:
    """φ̄ = φ + h M⁻¹ ([φ]ᵀ M φ + w_ext): the velocity after one step without contact forces (6,)."""
    M = body.M
    R = state.T_world_com[:3, :3]
    w_ext = np.concatenate([np.zeros(3), body.mass * (R.T @ np.asarray(gravity, float))])
    bias = spatial_cross(state.phi).T @ M @ state.phi
    return state.phi + h * np.linalg.solve(M, bias + w_ext)


def mobility(body: Body, state: BodyState, h: float) -> np.ndarray:
    """Σ_b = h² Ad M⁻¹ Adᵀ (6, 6), world frame: a world wrench w applied over the step moves a body point
    r by Γ(r) Σ_b w more than the free motion h Γ(r) Ad φ̄ (for a force f at r', w = Γ(r')ᵀ f)."""
    Ad = adjoint(state.T_world_com)
    return h * h * Ad @ np.linalg.solve(body.M, Ad.T)


def integrate(state: BodyState, phi_new: np.ndarray, h: float) -> BodyState:
    """The next state: T_world_com exp(h [φ]^) with φ = phi_new (body frame)."""
    return BodyState(state.T_world_com @ twist_exp(h * np.asarray(phi_new)), np.asarray(phi_new, float))
