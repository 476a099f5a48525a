"""The interaction trajectory (notes §3.5: θr(t) and C(t)), its contact events and its one versioned
persistence (``.icap.npz``, no pickled objects), used by the demo, batch and the add-on alike.

Version 2 adds to version 1 the measured noise levels, each estimate's 90 % interval, torque noise
and signal-to-noise ratio, the tracks of each event and its fit window; version 1 files still load
(the new fields empty / NaN).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import IcapError
from .noise import TrackNoise

__all__ = ["ContactEvent", "NoiseLevels", "InteractionTrajectory", "TRAJECTORY_VERSION"]

TRAJECTORY_FORMAT = "icap.InteractionTrajectory"
TRAJECTORY_VERSION = 2


@dataclass
class ContactEvent:
    """One contact event (one or more tracks whose onsets fall in one fit window) and the compliance
    estimated from the window around its onset.

    frame: onset frame (backdated); end: first frame after release of its last track; track: its first
    track's index, tracks: all its tracks' indices; window (2,): the fit's frames [a, b).
    Per joint, arrays (n,): estimate (the fit's C, NaN where not estimated: joints no track of the
    event loads), valid (bool), compliance (the value used: the estimate where valid, else the
    fallback), source ("estimate", "neighbour", "prior" or "unloaded"), reason (why a joint is
    invalid, "" when valid), stderr, interval (n, 2) the 90 % interval, torque_range (range of the
    measured torque over the window, N·m), torque_noise (σ_τ over the window's contact frames, N·m),
    snr (smoothed torque range over σ_τ); method: "eiv" or "ols".
    """

    frame: int
    end: int
    track: int
    estimate: np.ndarray
    valid: np.ndarray
    compliance: np.ndarray
    source: np.ndarray
    reason: np.ndarray
    stderr: np.ndarray
    torque_range: np.ndarray
    interval: np.ndarray = None
    torque_noise: np.ndarray = None
    snr: np.ndarray = None
    angle_snr: np.ndarray = None
    tracks: tuple = ()
    window: tuple = (0, 0)
    method: str = "eiv"

    def __post_init__(self):
        n = len(self.estimate)
        nan = np.full(n, np.nan)
        self.interval = np.full((n, 2), np.nan) if self.interval is None else np.asarray(self.interval, float)
        self.torque_noise = nan.copy() if self.torque_noise is None else np.asarray(self.torque_noise, float)
        self.snr = nan.copy() if self.snr is None else np.asarray(self.snr, float)
        self.angle_snr = nan.copy() if self.angle_snr is None else np.asarray(self.angle_snr, float)
        self.tracks = tuple(int(k) for k in self.tracks) or (int(self.track),)

    @property
    def flagged(self):
        """(n,) bool: joints this contact loads whose estimate was not valid (they took a fallback).
        The one home of the "flagged estimate" rule."""
        return (np.asarray(self.source) != "unloaded") & ~np.asarray(self.valid, bool)


@dataclass
class NoiseLevels:
    """Noise measured from the capture (solver.noise): angle (n,) rad per joint, tracks [TrackNoise]
    one per contact track (None for a track whose noise could not be measured)."""

    angle: np.ndarray
    tracks: list = field(default_factory=list)

    def describe(self, names=None):
        """Lines for a user: σθ of the joints and σf, σr of each track."""
        a = np.degrees(self.angle)
        out = [f"angle noise σθ {np.median(a):.3f}° median over joints (max {a.max():.3f}°)"] if len(a) else []
        for k, tn in enumerate(self.tracks):
            label = names[k] if names else f"track {k}"
            if tn is None:
                out.append(f"{label}: noise not measured (too few quiet frames)")
                continue
            sf = tn.force_sigma * 1e3
            sr = np.sqrt(np.diag(tn.point_cov)) * 1e3
            out.append(
                f"{label}: force noise σf ({sf[0]:.2f}, {sf[1]:.2f}, {sf[2]:.2f}) mN over "
                f"{tn.quiet_frames} quiet frames, point noise σr ({sr[0]:.2f}, {sr[1]:.2f}, {sr[2]:.2f}) mm"
            )
        return out


@dataclass
class InteractionTrajectory:
    """θr(t) and C(t) (§3.5): times (T,), theta_r (T, n), compliance (T, n) rad/(N·m), root (T, 4, 4)
    or None, events (list of :class:`ContactEvent`), torque (T, n) the contact torques used, or None,
    issues (list of str), noise (:class:`NoiseLevels` or None)."""

    times: np.ndarray
    theta_r: np.ndarray
    compliance: np.ndarray
    root: np.ndarray = None
    events: list = None
    torque: np.ndarray = None
    issues: list = None
    noise: NoiseLevels = None

    def __post_init__(self):
        self.times = np.asarray(self.times, float)
        self.theta_r = np.asarray(self.theta_r, float)
        self.compliance = np.asarray(self.compliance, float)
        T = len(self.times)
        if self.theta_r.ndim != 2 or len(self.theta_r) != T:
            raise IcapError(f"InteractionTrajectory: theta_r has shape {self.theta_r.shape}, expected ({T}, n)")
        if self.compliance.shape != self.theta_r.shape:
            raise IcapError(
                f"InteractionTrajectory: compliance has shape {self.compliance.shape}, theta_r "
                f"{self.theta_r.shape}; they must match"
            )
        if self.root is not None:
            self.root = np.asarray(self.root, float)
            if self.root.shape != (T, 4, 4):
                raise IcapError(f"InteractionTrajectory: root has shape {self.root.shape}, expected ({T}, 4, 4)")
        self.events = list(self.events or [])
        self.issues = list(self.issues or [])

    def save(self, path: str | Path) -> None:
        """Write a versioned .npz (no pickled objects), whole or not at all: into ``<path>.part`` beside
        it, renamed over ``path`` once complete (a full disk leaves no truncated file)."""
        n = self.theta_r.shape[1]
        arrays = dict(
            format=np.array(TRAJECTORY_FORMAT),
            version=np.array(TRAJECTORY_VERSION),
            times=self.times,
            theta_r=self.theta_r,
            compliance=self.compliance,
            has_root=np.array(self.root is not None),
            root=self.root if self.root is not None else np.zeros((0, 4, 4)),
            torque=self.torque if self.torque is not None else np.zeros((0, n)),
            issues=np.array(self.issues, dtype=str),
        )
        arrays.update(_events_to_arrays(self.events, n))
        arrays.update(_noise_to_arrays(self.noise, n))
        path = Path(path)
        part = path.with_name(path.name + ".part")
        try:
            with open(part, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(part, path)
        finally:
            part.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: str | Path) -> InteractionTrajectory:
        """Read a file written by :meth:`save` (version 1 or 2); IcapError naming the file when it is
        another version, another kind of file, or damaged."""
        d = _read_npz(path)
        try:
            return cls(
                times=d["times"],
                theta_r=d["theta_r"],
                compliance=d["compliance"],
                root=d["root"] if bool(d["has_root"]) else None,
                events=_events_from_arrays(d),
                torque=d["torque"] if len(d["torque"]) else None,
                issues=[str(x) for x in d.get("issues", [])],
                noise=_noise_from_arrays(d),
            )
        except (ValueError, KeyError, IndexError) as e:
            raise IcapError(f"{path}: {e}") from None


def _read_npz(path):
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile, OSError, ValueError on damaged files
        raise IcapError(f"{path}: not a readable interaction trajectory ({type(e).__name__}: {e})") from None
    if str(d.get("format", "")) != TRAJECTORY_FORMAT:
        raise IcapError(f"{path}: not an icap interaction trajectory (format {str(d.get('format', ''))!r})")
    if int(d["version"]) not in (1, TRAJECTORY_VERSION):
        raise IcapError(
            f"{path}: interaction trajectory version {int(d['version'])} is not supported "
            f"(this icap reads versions 1 and {TRAJECTORY_VERSION})"
        )
    missing = {"times", "theta_r", "compliance", "ev_int"} - d.keys()
    if missing:
        raise IcapError(f"{path}: missing field(s) {', '.join(sorted(missing))}")
    return d


def _events_to_arrays(events, n):
    E = len(events)
    return dict(
        ev_int=np.array([[e.frame, e.end, e.track, *e.window] for e in events], dtype=np.int64).reshape(E, 5),
        ev_float=np.array(
            [
                [
                    e.estimate,
                    e.compliance,
                    e.stderr,
                    e.torque_range,
                    e.torque_noise,
                    e.snr,
                    e.interval[:, 0],
                    e.interval[:, 1],
                    e.angle_snr,
                ]
                for e in events
            ]
        ).reshape(E, 9, n),
        ev_valid=np.array([e.valid for e in events], dtype=bool).reshape(E, n),
        ev_source=np.array([e.source for e in events], dtype="U16").reshape(E, n),
        ev_reason=np.array([e.reason for e in events], dtype="U64").reshape(E, n),
        ev_tracks=np.array([",".join(map(str, e.tracks)) for e in events], dtype="U64"),
        ev_method=np.array([e.method for e in events], dtype="U8"),
    )


def _events_from_arrays(d):
    out = []
    for k, (i, f, v, s, r) in enumerate(zip(d["ev_int"], d["ev_float"], d["ev_valid"], d["ev_source"], d["ev_reason"])):
        extra = {}
        if len(f) >= 8:  # version 2
            extra = dict(
                torque_noise=f[4],
                snr=f[5],
                interval=np.stack([f[6], f[7]], axis=1),
                angle_snr=f[8] if len(f) > 8 else None,  # written since the angle-SNR rule
                window=(int(i[3]), int(i[4])),
                method=str(d["ev_method"][k]),
                tracks=tuple(int(x) for x in str(d["ev_tracks"][k]).split(",") if x),
            )
        out.append(
            ContactEvent(
                frame=int(i[0]),
                end=int(i[1]),
                track=int(i[2]),
                estimate=f[0],
                valid=v,
                compliance=f[1],
                source=s,
                reason=r,
                stderr=f[2],
                torque_range=f[3],
                **extra,
            )
        )
    return out


def _noise_to_arrays(noise, n):
    if noise is None:
        return dict(noise_angle=np.zeros(0))
    tr = noise.tracks
    ok = np.array([t is not None for t in tr], dtype=bool)
    z3 = np.zeros((3, 3))
    return dict(
        noise_angle=np.asarray(noise.angle, float),
        noise_ok=ok,
        noise_force_cov=np.array([t.force_cov if t is not None else z3 for t in tr]).reshape(-1, 3, 3),
        noise_force_offset=np.array([t.force_offset if t is not None else np.zeros(3) for t in tr]).reshape(-1, 3),
        noise_point_cov=np.array([t.point_cov if t is not None else z3 for t in tr]).reshape(-1, 3, 3),
        noise_frames=np.array(
            [[t.quiet_frames, t.point_frames] if t is not None else [0, 0] for t in tr], dtype=np.int64
        ).reshape(-1, 2),
    )


def _noise_from_arrays(d):
    if len(d.get("noise_angle", ())) == 0:
        return None
    tracks = [
        TrackNoise(fc, fo, pc, int(fr[0]), int(fr[1])) if ok else None
        for ok, fc, fo, pc, fr in zip(
            d["noise_ok"], d["noise_force_cov"], d["noise_force_offset"], d["noise_point_cov"], d["noise_frames"]
        )
    ]
    return NoiseLevels(angle=d["noise_angle"], tracks=tracks)
