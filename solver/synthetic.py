"""Synthetic interaction captures with known ground truth: the quasi-static compliant hand (eq. 1, 2)
in contact with a simple surface under exact (circular-cone) Coulomb friction.

Each frame solves, by Newton's method on the full nonlinear kinematics (independent of the LCP
synthesis of ``solver.synthesis``, so that each can check the other):

    θ − θr − C J_p(θ)ᵀ f = 0                        equilibrium, eq. 1 with τ = J_pᵀ f (eq. 2)
    gap(θ) = 0                                      the contact proxy touches the surface
    stick:  P_t (x_m(θ) − a) = 0,  |f_t| <= μ f_n   the link's material point at the contact holds
    slide:  f_t = −μ f_n ŝ                          on the cone's edge, against the slip ŝ

with f the force on the hand, f_n = n·f >= 0, a the contact point of the previous frame and x_m(θ)
the material point of the link that was there (a sliding step uses the slip direction of its stick
trial: return mapping).  The contact breaks when the normal force would pull (no velcro).

:func:`write_capture` turns the result into a real capture: C3D with markers and the sensor's six
analog channels, and the same as CSV files, with chosen noise.

A feature of the library, shipped with it (not test scaffolding): a lab or a user checks a capture
set-up, an estimate or a resimulation against a capture whose truth is known.  tools/make_sample.py
makes the extension's sample stroke with it; the tests and benchmarks use it as their independent
answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .capture import Capture
from .io import write_c3d, write_ft_csv, write_marker_csv
from .kinematics import forward_kinematics, point_jacobians
from .markerset import marker_positions
from .sensor import ForceSensor
from .setup import CaptureSetup, save_capture_setup
from .spatial import invert_transform, make_transform, transform_points

__all__ = [
    "Plane",
    "Ball",
    "QuasiStaticResult",
    "simulate_quasistatic",
    "write_capture",
    "stroke_take",
    "plate_mesh",
    "STROKE_PLATE_EXTENT",
]

# The stroke's plate is a strip under the index finger (x, y extent in the world, m): the other,
# curled fingers hang lower than the plate's top and must not meet it.
STROKE_PLATE_EXTENT = ((0.11, 0.22), (0.017, 0.05))


def plate_mesh(height, extent=STROKE_PLATE_EXTENT, thickness=0.005):
    """A closed box mesh (vertices (8, 3), faces (12, 3)) whose top face is the plate at ``height``."""
    (x0, x1), (y0, y1) = extent
    z0, z1 = height - thickness, height
    V = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], float)
    F = np.array(
        [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ]
    )
    return V, F


@dataclass(frozen=True)
class Plane:
    """The half-space below the plane through ``point`` with outward unit ``normal``."""

    point: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)

    def distance(self, x):
        """Signed distance (..., ) of points x (..., 3) and the outward normal (..., 3) there."""
        n = np.asarray(self.normal, float) / np.linalg.norm(self.normal)
        return (np.asarray(x) - self.point) @ n, np.broadcast_to(n, np.shape(x))


@dataclass(frozen=True)
class Ball:
    """A solid sphere of ``radius`` at ``center``."""

    center: tuple
    radius: float

    def distance(self, x):
        d = np.asarray(x) - self.center
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        return r[..., 0] - self.radius, d / np.maximum(r, 1e-12)


@dataclass
class QuasiStaticResult:
    """theta (T, n); force (T, 3) on the hand (world); point (T, 3) contact point, NaN when free;
    state (T,) 0 free, 1 stick, 2 slide; residual (T,) of the Newton solve; success, message."""

    theta: np.ndarray
    force: np.ndarray
    point: np.ndarray
    state: np.ndarray
    residual: np.ndarray
    success: bool = True
    message: str = ""

    @classmethod
    def of(cls, theta, force, point, state, residual):
        """The result, successful when every frame's Newton residual is below 1e-8."""
        worst = residual.max(initial=0.0)
        return cls(
            theta,
            force,
            point,
            state,
            residual,
            success=bool(worst < 1e-8),
            message=f"{int((state > 0).sum())} frames in contact ({int((state == 2).sum())} sliding); "
            f"worst residual {worst:.2e}",
        )


def _newton(fun, u, tol=1e-12, iters=30, h=1e-7):
    """Solve fun(u) = 0 by Newton's method with a forward-difference Jacobian; fun takes a batch (B, k)."""
    k = len(u)
    for _ in range(iters):
        batch = np.vstack([u, u + h * np.eye(k)])
        F = fun(batch)
        r = F[0]
        if np.abs(r).max() < tol:
            break
        J = (F[1:] - r).T / h
        try:
            step = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
        u = u + step
        if np.abs(step).max() < 1e-14:
            break
    return u, np.abs(fun(u[None])[0]).max()


def simulate_quasistatic(
    model,
    theta_r: ArrayLike,
    compliance: ArrayLike,
    surface,
    proxy: int,
    mu: float = 0.6,
    root: ArrayLike | None = None,
) -> QuasiStaticResult:
    """The quasi-static interaction of proxy ``proxy`` (an index into ``model.proxies``) with ``surface``.

    theta_r (T, n) reference trajectory; compliance (T, n) diagonal C(t) in rad/(N·m); root
    T_world_root (4, 4) fixed.  Returns a :class:`QuasiStaticResult`.
    """
    theta_r = np.asarray(theta_r, float)
    C = np.broadcast_to(np.asarray(compliance, float), theta_r.shape)
    T, n = theta_r.shape
    sphere = model.proxies[proxy]
    link, c_local, rad = sphere.link, np.array(sphere.center), sphere.radius
    root = np.eye(4) if root is None else np.asarray(root, float)

    def geometry(theta):
        """Link poses (B, 4, 4), sphere centres (B, 3), contact points (B, 3), normals, gaps."""
        F = forward_kinematics(model, theta, root)[:, link]
        c = transform_points(F, c_local)
        d, nrm = surface.distance(c)
        return F, c, c - rad * nrm, nrm, d - rad

    theta = theta_r.copy()
    force, point = np.zeros((T, 3)), np.full((T, 3), np.nan)
    state, residual = np.zeros(T, np.int8), np.zeros(T)
    anchor = m_local = None
    for k in range(T):
        F0, _, p0, n0, g0 = (a[0] for a in geometry(theta_r[k][None]))
        if anchor is None:
            if g0 >= 0:
                continue  # free: θ = θr
            anchor = p0 - g0 * n0  # first touch: onto the surface
            m_local = transform_points(invert_transform(F0), p0)
        t1, t2 = _tangents(n0)

        def equilibrium(theta_b, f_b):
            Fb, cb, pb, nb, gb = geometry(theta_b)
            Jp = point_jacobians(model, theta_b, [link], pb[:, None], root)[:, 0]  # (B, 3, n)
            eq = theta_b - theta_r[k] - C[k] * np.einsum("bin,bi->bn", Jp, f_b)
            xm = transform_points(Fb, m_local)
            return eq, gb, xm - anchor, nb

        def stick(u):
            th, f = u[:, :n], u[:, n:]
            eq, g, dx, nb = equilibrium(th, f)
            return np.concatenate([eq, g[:, None], (dx @ t1)[:, None], (dx @ t2)[:, None]], axis=1)

        u0 = np.concatenate([theta[k - 1] if k and state[k - 1] else theta_r[k], force[k - 1] if k else np.zeros(3)])
        u, res = _newton(stick, u0)
        th, f = u[:n], u[n:]
        fn = f @ n0
        ft = f - fn * n0
        st = 1
        if fn > 0 and np.linalg.norm(ft) > mu * fn:
            s_dir = -ft / np.linalg.norm(ft)  # slip opposes the trial friction

            def slide(v):
                th_b, fn_b = v[:, :n], v[:, n]
                f_b = fn_b[:, None] * (geometry(th_b)[3] - mu * s_dir)
                eq, g, _, _ = equilibrium(th_b, f_b)
                return np.concatenate([eq, g[:, None]], axis=1)

            v, res = _newton(slide, np.concatenate([th, [fn]]))
            th, fn = v[:n], v[n]
            f = fn * (geometry(th[None])[3][0] - mu * s_dir)
            st = 2
        if not fn > 0:  # would pull: the contact breaks
            anchor = m_local = None
            continue
        Fk, _, pk, _, _ = (a[0] for a in geometry(th[None]))
        theta[k], force[k], point[k], state[k], residual[k] = th, f, pk, st, res
        anchor, m_local = pk, transform_points(invert_transform(Fk), pk)
    return QuasiStaticResult.of(theta, force, point, state, residual)


def _tangents(n):
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def stroke_take(model, rate=500.0, duration=1.6, stiffness_scale=1.0, depth=0.02):
    """An index finger stroking a plate: (times, θr (T, n), C (T, n), root (4, 4), plate, proxy index).

    The other fingers and the thumb are curled out of the way; the root holds the hand 5 cm above
    the plate, palm down.  θr lowers the index fingertip ``depth`` below the plate, draws it back by
    flexing and lifts it.  C is a plausible finger compliance (MCP 1.5, PIP 2.5, DIP 4, abduction 1,
    wrist 0.5 rad/(N·m)) times ``stiffness_scale``, varying slowly (±10 %).
    """
    T = int(round(duration * rate))
    t = np.arange(T) / rate
    theta_r = np.zeros((T, model.n))
    base = np.zeros(model.n)
    for i, name in enumerate(model.names):
        if name.endswith(".flex") and not name.startswith(("index", "palm")):
            base[i] = 0.7 * model.limits[i, 1]
    theta_r[:] = base
    s = np.clip((t - 0.3) / 1.0, 0, 1)
    press = np.sin(np.pi * s) ** 2  # 0 -> 1 -> 0 over the stroke
    drag = 0.5 - 0.5 * np.cos(np.pi * s)
    i_mcp, i_pip, i_dip = (model.index(f"index_{j}.flex") for j in ("proximal", "middle", "distal"))
    theta_r[:, i_mcp] = 0.25 + 0.45 * press * (1 - 0.3 * drag) + 0.25 * drag
    theta_r[:, i_pip] = 0.35 + 0.35 * drag
    theta_r[:, i_dip] = 0.2 + 0.2 * drag
    C = np.full(model.n, 3.0)
    for i, name in enumerate(model.names):
        C[i] = (
            0.5
            if name.startswith("palm")
            else 1.0
            if name.endswith(".abd")
            else 1.5
            if "proximal" in name or "metacarpal" in name
            else 2.5
            if "middle" in name
            else 4.0
        )
    C = C * stiffness_scale * (1 + 0.1 * np.sin(2 * np.pi * 0.4 * t))[:, None]
    # place the plate where the free reference fingertip passes `depth` below it at full press
    proxy = max((k for k, p in enumerate(model.proxies) if p.link == i_dip), key=lambda k: model.proxies[k].center[0])
    root = make_transform(p=(0.0, 0.0, 0.05))
    F = forward_kinematics(model, theta_r, root)[:, i_dip]
    c = transform_points(F, model.proxies[proxy].center)
    lowest = c[:, 2].min() - model.proxies[proxy].radius
    plate = Plane(point=(0.0, 0.0, lowest + depth), normal=(0.0, 0.0, 1.0))
    return t, theta_r, C, root, plate, proxy


def write_capture(
    path_stem,
    model,
    marker_set,
    times,
    theta,
    root,
    force,
    point,
    sensor_pose,
    plate_height,
    rng=None,
    sigma_marker=0.0,
    sigma_force=0.0,
    sigma_torque=None,
    truth=None,
):
    """Write a capture: ``<stem>.c3d`` (markers + six analog channels fx..tz of the plate sensor, in N
    and N·m, at the marker rate), ``<stem>_markers.csv``, ``<stem>_ft.csv``, ``<stem>.json`` (the
    capture setup: sensor pose, plate height, marker set) and, when ``truth`` is given,
    ``<stem>.truth.npz`` (its arrays, e.g. θr and C).

    The sensor reads the load on its plate, −force (force on the hand), with the torque about its
    origin; noise is Gaussian with the given σ (m, N, N·m).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    stem = Path(path_stem)
    T = len(times)
    root = np.broadcast_to(root, (T, 4, 4))
    x = marker_positions(model, marker_set, theta, root)
    x = x + rng.normal(scale=sigma_marker, size=x.shape) if sigma_marker else x
    R, p0 = sensor_pose[:3, :3], sensor_pose[:3, 3]
    f_s = -(force @ R)  # load on the plate, sensor frame
    p_s = np.where(np.isfinite(point), point, p0 + R @ [0, 0, plate_height]) - p0
    p_s = p_s @ R
    wrench = np.concatenate([f_s, np.cross(p_s, f_s)], axis=1)
    sigma_torque = sigma_force * 0.01 if sigma_torque is None else sigma_torque
    wrench += np.concatenate(
        [rng.normal(scale=sigma_force, size=(T, 3)), rng.normal(scale=sigma_torque, size=(T, 3))], axis=1
    )
    rate = float(np.round(1.0 / np.median(np.diff(times)), 6))
    cap = Capture(
        times=times,
        rate=rate,
        marker_names=marker_set.names,
        markers=x,
        analog_names=("fx", "fy", "fz", "tx", "ty", "tz"),
        analog=wrench,
        analog_rate=rate,
        analog_units=("N",) * 3 + ("N·m",) * 3,
        analog_start=float(times[0]),
        source=str(stem),
    )
    write_c3d(stem.with_suffix(".c3d"), cap)
    write_marker_csv(stem.parent / f"{stem.name}_markers.csv", cap)
    write_ft_csv(stem.parent / f"{stem.name}_ft.csv", times, wrench)
    setup = CaptureSetup(
        sensors=[ForceSensor("plate", np.asarray(sensor_pose, float), plate_height=plate_height)], marker_set=marker_set
    )
    save_capture_setup(setup, stem.with_suffix(".json"), model)
    if truth:
        np.savez_compressed(stem.parent / f"{stem.name}.truth.npz", **{k: np.asarray(v) for k, v in truth.items()})
    return cap
