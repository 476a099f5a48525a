"""Contacts from 6-axis force/torque sensors (§3.2): the measured wrench as the force on the hand,
its point of application on the sensor's top plate, and the link it acts on.

Sensor frame: origin at the sensor's measuring point, z the plate normal (out of the top surface),
the top surface the plane z = ``plate_height``.  The sensor reports the load applied to its plate,
(f, τ) with τ about the sensor origin, so the force on the hand is −f (Newton's third law).

A point force f at p = (p_x, p_y, h) on the top plate gives τ = p × f, hence the centre of pressure

    p_x = (h f_x − τ_y) / f_z,    p_y = (τ_x + h f_y) / f_z,

defined where |f_z| is above a threshold (a free moment about z, from a finger pad twisting on the
plate, does not move it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .capture import resample_analog
from .compliance import ContactTrack
from .errors import IcapError
from .io.checks import FORCE_UNITS, TORQUE_UNITS, unit_key
from .kinematics import forward_kinematics
from .spatial import transform_points

__all__ = ["ForceSensor", "sensor_wrench", "centre_of_pressure", "contact_tracks", "ContactTracks"]


@dataclass(frozen=True)
class ForceSensor:
    """A 6-axis sensor: ``pose`` T_world_sensor (4, 4); ``channels`` the six analog channel names
    (fx, fy, fz, tx, ty, tz); ``plate_height`` (m); ``calibration`` (6, 6) mapping the six channels
    (e.g. volts) to (f in N, τ in N·m), identity when the channels are already calibrated."""

    name: str
    pose: np.ndarray
    channels: tuple = ("fx", "fy", "fz", "tx", "ty", "tz")
    plate_height: float = 0.0
    calibration: np.ndarray = None


def _si_factors(capture, sensor):
    """(6,) what turns the six channels, in the units the capture states, into N and N·m (a Nexus or
    C3D force plate's moments come in N·mm): "" is taken as N / N·m; any other unit (volts, counts) is
    an IcapError naming the channel, as only a calibration matrix can convert it."""
    names = list(capture.analog_names)
    out = []
    for k, c in enumerate(sensor.channels):
        stated = capture.analog_units[names.index(c)].strip()
        u = unit_key(stated)
        table = FORCE_UNITS if k < 3 else TORQUE_UNITS
        if u and u not in table:
            want = "a force (N, kN, mN)" if k < 3 else "a torque (N.m, N.mm, N.cm)"
            raise IcapError(
                f"sensor {sensor.name!r}: channel {c!r} is in {stated!r}, not {want}: give the sensor a "
                f"calibration matrix that turns its channels into N and N·m"
            )
        out.append(table.get(u, 1.0))
    return np.array(out)


def sensor_wrench(capture, sensor: ForceSensor) -> np.ndarray:
    """(T, 6) the load on the sensor plate (f, τ) in the sensor frame (N, N·m), on the motion clock,
    anti-aliased: the channels through the sensor's calibration matrix, or, without one, in the
    units the capture states them (:func:`_si_factors`)."""
    if not len(capture.analog_names):
        raise IcapError(
            f"{capture.source}: sensor {sensor.name!r} needs its channels {', '.join(sensor.channels)} and the "
            f"capture has no analog channels: give its force/torque file (the setup's sensor_file, or sensor_path=)"
        )
    raw = resample_analog(capture, list(sensor.channels))
    if sensor.calibration is None:
        return raw * _si_factors(capture, sensor)
    C = np.asarray(sensor.calibration, float)
    if C.shape != (6, 6):
        raise IcapError(f"sensor {sensor.name!r}: calibration matrix has shape {C.shape}, expected (6, 6)")
    return raw @ C.T


def centre_of_pressure(wrench: ArrayLike, plate_height: float, min_normal_force: float) -> np.ndarray:
    """(T, 3) centre of pressure on the top plate in the sensor frame; NaN where |f_z| < min_normal_force."""
    f, tau = wrench[:, :3], wrench[:, 3:]
    h = plate_height
    fz = f[:, 2]
    ok = np.abs(fz) >= min_normal_force
    safe = np.where(ok, fz, 1.0)
    p = np.stack([(h * f[:, 0] - tau[:, 1]) / safe, (tau[:, 0] + h * f[:, 1]) / safe, np.full(len(fz), h)], 1)
    p[~ok] = np.nan
    return p


class ContactTracks(list):
    """The tracks :func:`contact_tracks` made (a list of :class:`ContactTrack`), with ``issues``: the
    soft problems it found (list of str)."""

    def __init__(self, tracks=(), issues=()):
        super().__init__(tracks)
        self.issues = list(issues)


def contact_tracks(model, capture, sensors, theta, root=None, *, min_normal_force=0.2) -> ContactTracks:
    """One :class:`ContactTrack` per sensor: force on the hand (world, every frame, noise included),
    the contact point (world, NaN where the normal force is below ``min_normal_force``) and the link:
    the one whose proxy surface is nearest to the contact point over the frames in contact.

    theta (T, n) and root (T, 4, 4) from IK on the same clock.  A sensor that never sees
    ``min_normal_force`` still gives a track (forces only, points NaN) and an entry in the returned
    :class:`ContactTracks`' ``issues`` (the capture is not changed).
    """
    theta = np.asarray(theta, float)
    frames = forward_kinematics(model, theta, root)  # (T, n, 4, 4)
    centers = transform_points(frames[:, model.proxy_links], model.proxy_centers[None])  # (T, P, 3)
    tracks = ContactTracks()
    for s in sensors:
        w = sensor_wrench(capture, s)
        if np.any(~np.isfinite(w)):
            bad = np.flatnonzero(~np.all(np.isfinite(w), axis=1))
            raise IcapError(
                f"{capture.source}: sensor {s.name!r} has no data at motion frames "
                f"{bad[0]}..{bad[-1]} (outside the analog span)"
            )
        pose = np.asarray(s.pose, dtype=float)
        force_on_hand = -(w[:, :3] @ pose[:3, :3].T)
        points = transform_points(pose, centre_of_pressure(w, s.plate_height, min_normal_force))
        contact = np.all(np.isfinite(points), axis=1)
        if not contact.any():
            tracks.issues.append(f"{capture.source}: sensor {s.name!r} never reaches {min_normal_force} N")
            link = int(model.proxy_links[0])
        else:
            gap = np.linalg.norm(centers[contact] - points[contact][:, None], axis=-1) - model.proxy_radii
            link = int(model.proxy_links[np.argmin(np.median(gap, axis=0))])  # the proxy nearest overall
        tracks.append(ContactTrack(link, points, force_on_hand, name=s.name))
    return tracks
