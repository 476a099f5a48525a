"""A capture setup: what a lab knows besides the capture file (its sensors and marker set), and the
one call that turns a take into joint angles and contact tracks (§3.2).

The setup is a versioned JSON file, by default next to the capture as ``<stem>.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .capture import combine
from .errors import IcapError, warn_issues
from .ik import solve_ik
from .io import read_capture
from .markerset import MarkerSet, default_marker_set, marker_set_from_dict
from .protocols import PROTOCOLS
from .sensor import ForceSensor, contact_tracks

__all__ = ["CaptureSetup", "save_capture_setup", "load_capture_setup", "setup_beside", "Take", "load_take"]

SETUP_FORMAT = "icap.CaptureSetup"
SETUP_VERSION = 1


@dataclass
class CaptureSetup:
    """sensors: [ForceSensor]; marker_set: MarkerSet (None: the default hand's); sensor_file: the file
    holding the sensors' channels when it is not the capture itself (e.g. markers in a C3D or CSV, the
    force/torque in a CSV), relative to the setup's folder; time_offset (s): a sensor sample at time t
    of its file was recorded at capture time t + time_offset."""

    sensors: list = field(default_factory=list)
    marker_set: MarkerSet = None
    time_offset: float = 0.0
    sensor_file: str = ""


def save_capture_setup(setup: CaptureSetup, path, model=None) -> None:
    d = {
        "format": SETUP_FORMAT,
        "version": SETUP_VERSION,
        "time_offset": setup.time_offset,
        "sensor_file": setup.sensor_file,
        "sensors": [
            {
                "name": s.name,
                "pose": np.asarray(s.pose).tolist(),
                "plate_height": s.plate_height,
                "channels": list(s.channels),
                "calibration": None if s.calibration is None else np.asarray(s.calibration).tolist(),
            }
            for s in setup.sensors
        ],
    }
    if setup.marker_set is not None:
        d["marker_set"] = setup.marker_set.to_dict(model)
    Path(path).write_text(json.dumps(d, indent=1))


def load_capture_setup(path, model) -> CaptureSetup:
    """Read a setup JSON; IcapError naming the file and the field on bad content."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IcapError(f"{path}: not a valid capture setup ({e})") from None
    if not isinstance(d, dict) or d.get("format") != SETUP_FORMAT:
        raise IcapError(f"{path}: field 'format' is not {SETUP_FORMAT!r}")
    if d.get("version") != SETUP_VERSION:
        raise IcapError(f"{path}: capture setup version {d.get('version')!r} is not supported")
    sensors = []
    for k, s in enumerate(d.get("sensors", [])):
        try:
            pose = np.array(s["pose"], float)
            if pose.shape != (4, 4):
                raise IcapError(f"pose has shape {pose.shape}")
            sensors.append(
                ForceSensor(
                    str(s.get("name", f"sensor{k}")),
                    pose,
                    tuple(s.get("channels", ForceSensor.channels)),
                    float(s.get("plate_height", 0.0)),
                    None if s.get("calibration") is None else np.array(s["calibration"], float),
                )
            )
        except (KeyError, TypeError, ValueError) as e:
            raise IcapError(f"{path}: sensors[{k}]: {e}") from None
    ms = marker_set_from_dict(d["marker_set"], model, source=f"{path} (marker_set)") if "marker_set" in d else None
    sensor_file = str(d.get("sensor_file", "") or "")
    if sensor_file and not Path(sensor_file).is_absolute():
        sensor_file = str(path.parent / sensor_file)
    return CaptureSetup(
        sensors=sensors,
        marker_set=ms,
        time_offset=float(d.get("time_offset", 0.0)),
        sensor_file=sensor_file,
    )


def setup_beside(path, model) -> CaptureSetup:
    """The capture setup of the capture file ``path``: ``<stem>.json`` beside it when there is one,
    else the default (the default marker set, no sensors).  The one home of that rule."""
    side = Path(path).with_suffix(".json")
    return load_capture_setup(side, model) if side.exists() else CaptureSetup()


@dataclass
class Take:
    """A take ready for estimation: the capture, the IK result (θ, root, flags), the contact tracks, the
    setup, and issues (list of str): the capture's and those the tracks found."""

    capture: object
    ik: object
    tracks: list
    setup: CaptureSetup
    issues: list = field(default_factory=list)


def load_take(path, model, setup=None, sensor_path=None, **read_options) -> Take:
    """Read a capture, solve IK for its markers and make contact tracks from its sensors.

    setup: a CaptureSetup, a path to its JSON, or None for ``<stem>.json`` next to the capture (or,
    if there is none, the default marker set and no sensors).  sensor_path (or the setup's
    ``sensor_file``): a second file whose analog channels are the sensors', put on the capture's clock
    with the setup's ``time_offset`` (:func:`solver.capture.combine`, which refuses spans that barely
    overlap).
    """
    path = Path(path)
    if setup is None:
        setup = setup_beside(path, model)
    elif not isinstance(setup, CaptureSetup):
        setup = load_capture_setup(setup, model)
    capture = read_capture(path, **read_options)
    sensor_path = sensor_path or setup.sensor_file
    if sensor_path:
        capture = combine(capture, read_capture(sensor_path), time_offset=setup.time_offset)
    ms = setup.marker_set or default_marker_set(model)
    try:
        ms.check(model, capture)
    except ValueError as e:
        if setup.marker_set is not None:
            raise
        raise IcapError(
            f"{e}; these are the default hand's markers: describe this capture's markers in a capture setup "
            f"{path.with_suffix('.json').name!r} beside it (its marker_set), or fit the subject's hand to them "
            f"with solver.fit_subject and a marker protocol ({', '.join(PROTOCOLS)})"
        ) from None
    ik = solve_ik(model, ms, capture)
    tracks = contact_tracks(model, capture, setup.sensors, ik.theta, ik.root) if setup.sensors else []
    issues = list(capture.issues) + warn_issues(list(getattr(tracks, "issues", [])))
    return Take(capture=capture, ik=ik, tracks=list(tracks), setup=setup, issues=issues)
