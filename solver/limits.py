"""Joint limits, joint damping and the start-inside ramp of the synthesis (issue 16).

Joint limits (§7.1.3 extended).  A limit θ_min,j <= θ_j(k+1) (or θ_j(k+1) <= θ_max,j) is a contact in
joint space: a unilateral row of the step's LCP whose unknown is the limit's constraint torque
τ_j >= 0, complementary to the gap.  With the hand's generalised force Jᵀ f + U_Lᵀ τ, eq. 7 (without
θ_err) gives θ(k+1) = θr + C (Jᵀ f + U_Lᵀ τ), so with u_j = ±e_j (n,) the row of a lower (+) or upper
(−) limit of joint j,

    w_j = ±(θ_j(k+1) − θ_lim,j) = q_Lj + u_jᵀ C (Jᵀ f + U_Lᵀ τ) >= 0  ⊥  τ_j >= 0,
    q_Lj = ±(θr_j − θ_lim,j),                                                        (L1)

exact in θ (the hand's joint-space response is linear).  In the factored mobility U Σ Uᵀ of the
contacts (:class:`solver.synthesis._Mobility`) the limit rows are rows ``A_L`` (L, r) with u_j on the
hand's n columns and zeros on the bodies': the cross terms A Σ A_Lᵀ = Dᵀ J C u_j couple a limit to the
contacts on its finger, so a finger pressed by a prop stops at its limit and its contact force rises.

Joint damping (response time τ_r, s).  The quasi-static joint K (θ − θr) = Jᵀ f (K = C⁻¹) with a
damper B θ̇ (B = τ_r K) is the first-order system τ_r θ̇ = θr + C Jᵀ f − θ.  Over a step of length h
with θr and f held, its exact solution is

    θ(k+1) = a θ(k) + (1 − a)(θr + C Jᵀ f),   a = exp(−h / τ_r),                    (D1)

i.e. the undamped step with θr' = a θ(k) + (1 − a) θr and C' = (1 − a) C (:func:`damped_target`); a
finger that loses its equilibrium then reaches the new one with time constant τ_r instead of in one
step.  τ_r = 0 gives a = 0: the undamped step, bit for bit (the target is not touched).

The default is τ_r = 0, the notes' quasi-static model, on purpose: the estimation fits θr and C to a
capture under that model, so whatever relaxation the subject's fingers had is already in θr and C,
and a damped resimulation of a capture against its own scene departs from it (the shipped sample on
its captured plate, ``benchmarks/synthesis.py``: RMS force error 1.95 % at τ_r = 0, 2.5 % at 5 ms,
7.7 % at 20 ms).  For a scene the capture did not have, where fingers lose their equilibrium (slide
off an edge, snap off a wedge, close hard on a new prop), τ_r ≈ 0.02 s is the physical value: a
finger's relaxation time, the ratio B/K of the damping to the stiffness of its impedance, which
identified fingertip impedances put at the order of 10–30 ms (Hajian & Howe 1997, "Identification of
the mechanical impedance at the human finger tip", J. Biomech. Eng. 119: damping of a few N·s/m
against stiffnesses of a few hundred N/m; digits are overdamped after a quick release, "Mechanical
properties of the human hand digits: age-related differences", Clin. Biomech. 29, 2014).  With it
the grasp survey ``benchmarks/grasps.py`` has no snaps (README, Limitations).

Start inside (the ramp).  When the first frame puts hand proxies up to d₀ > RAMP_MIN_DEPTH inside a body, every hand
contact's separation is offset by the allowed overlap δ(t) = d₀ (1 − t / t_ramp) for t < t_ramp
(0 after it): the surfaces grow back from where the hand starts to where they are, so the fingers
are pushed out at d₀ / t_ramp at most (the depenetration rate) rather than in one step.  In the
ramp's steps the joint speed bound ω (DEPENETRATION_SPEED, ``depenetration_speed``) bounds θ(k+1) to
θ(k) ± ω h as limit rows of the step's LCP, beside the joint limits (a box in joint space,
:func:`solver.synthesis._step_limits`).  t is the ramp's own clock: it advances by h in a step solved
at the schedule's overlap; a step with no solution there is solved at the smallest overlap between
it and the hand's depth that has one, and the clock moves to where the schedule allows that overlap
(not at all in a step held back at the hand's depth, :func:`solver.synthesis._depenetrate`), so no
joint turns faster than ω to resolve the overlap, and the ramp takes longer instead.  The ramp goes
on while the hand is still inside or a joint was at the speed bound in its last step.  Where it stalls
(no step moves the hand further out, the pushes being linearised where each step starts) or is still
inside after twice its schedule, a way out further away is searched for once, per finger and for the
palm (:mod:`solver.escape`), and the stuck joints move there at ω (ω · DEPENETRATION_TIME / t_ramp with
a longer schedule) with their contacts set aside (:func:`solver.synthesis._escape_step`); the report
says which, over which frames, or that none exists within the limits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "RAMP_MIN_DEPTH",
    "DEPENETRATION_SPEED",
    "DEPENETRATION_TIME",
    "LimitId",
    "limit_rows",
    "outside_limits",
    "damped_target",
    "allowed_overlap",
    "clip_to_limits",
]

LIMIT_TOLERANCE = 1e-9  # rad: a joint this far beyond a bound after a solve adds its limit row
# m: a first frame at most this deep inside a body is resolved in the first step (a capture that starts in
# contact has its reference a few mm inside the surface it presses); a deeper one by the ramp.
RAMP_MIN_DEPTH = 0.005
# rad/s: the fastest a joint may turn while the ramp pushes the hand out of a body it starts inside
# (40 rad/s ≈ 2300°/s, 4.6° a step at 500 Hz): about the fastest finger joints move in voluntary
# motion (peak MCP/PIP velocities of ballistic finger flexion, taps and keystrokes are of the order of
# 1000–3000°/s), so that the resolution of an overlap is never faster than a finger can move.
DEPENETRATION_SPEED = 40.0
# s: the start-inside ramp's default schedule (20 steps at 500 Hz); an escape turns at DEPENETRATION_SPEED
# with it and proportionally slower with a longer one (solver.synthesis._escape_reach)
DEPENETRATION_TIME = 0.04


class LimitId(NamedTuple):
    """A limit row: joint index and side (-1 the lower bound, +1 the upper)."""

    joint: int
    side: int


def limit_rows(ids: list, limits: np.ndarray, theta_r: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The LCP rows (L1) of the limits ``ids`` (L LimitId): A_L (L, r) with u_j = ±e_j on the hand's
    columns (+ for a lower bound), and q_L (L,) = ±(θr_j − θ_lim,j) (rad), θr the step's target (n,),
    limits (n, 2)."""
    A = np.zeros((len(ids), r))
    q = np.zeros(len(ids))
    for i, (j, side) in enumerate(ids):
        sign = -float(side)  # lower (side -1): +e_j; upper (side +1): −e_j
        A[i, j] = sign
        q[i] = sign * (theta_r[j] - limits[j, 0 if side < 0 else 1])
    return A, q


def outside_limits(theta: np.ndarray, limits: np.ndarray, tol: float = LIMIT_TOLERANCE) -> list:
    """The LimitIds that θ (n,) violates by more than ``tol`` (rad)."""
    lo = np.flatnonzero(theta < limits[:, 0] - tol)
    hi = np.flatnonzero(theta > limits[:, 1] + tol)
    return [LimitId(int(j), -1) for j in lo] + [LimitId(int(j), 1) for j in hi]


def clip_to_limits(theta: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """θ (n,) clipped to the limits (n, 2): the solution of the limit rows alone (no contact)."""
    return np.clip(theta, limits[:, 0], limits[:, 1])


def damped_target(theta_r: np.ndarray, C: np.ndarray, theta: np.ndarray, h: float, tau: float):
    """(θr', C') of (D1) for response time ``tau`` (s) over a step h (s) from θ(k) = theta; the inputs
    themselves when tau == 0."""
    if tau <= 0:
        return theta_r, C
    a = np.exp(-h / tau)
    return a * theta + (1.0 - a) * theta_r, (1.0 - a) * C


def allowed_overlap(depth: float, t: float, ramp: float) -> float:
    """δ(t) = depth (1 − t / ramp) for 0 <= t < ramp, else 0 (m): the overlap a hand that starts
    ``depth`` inside a body may still have at time t (s) from the run's start."""
    if depth <= 0 or ramp <= 0 or t >= ramp:
        return 0.0
    return depth * (1.0 - max(t, 0.0) / ramp)
