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
from .protocols import MARKER_HEIGHT, PROTOCOLS, marker_protocol
from .sensor import ForceSensor, contact_tracks
from .subject import fit_subject

__all__ = [
    "CaptureSetup",
    "save_capture_setup",
    "load_capture_setup",
    "setup_beside",
    "Take",
    "load_take",
    "protocol_choices",
    "fit_protocol",
]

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
    subject: object = None  # the SubjectFit when a marker protocol fitted the subject's hand (its .model solved)
    protocol: str = ""


def protocol_choices():
    """[(name, label, description)] of the marker protocols (:data:`solver.PROTOCOLS`, the one list),
    the description counted from each template: markers on the back of the hand, per finger, on the
    thumb.  For menus (the import dialog's Marker Protocol) and ``--protocol`` help."""
    out = []
    for name, template in PROTOCOLS.items():
        back = sum(b == "palm" for b in template.values())
        thumb = sum(b.startswith("thumb_") for b in template.values())
        per = {sum(b.startswith(f"{f}_") for b in template.values()) for f in ("index", "middle", "ring", "little")}
        fingers = f"{per.pop()} per finger" if len(per) == 1 else "on the fingers"
        text = (
            f"{len(template)} markers: {back} on the back of the hand, {fingers}, {thumb} on the thumb; "
            f"the subject's hand fitted to them"
        )
        out.append((name, name.replace("_", " ").title(), text))
    return out


def describe_subject(fit, protocol) -> str:
    """One line of a subject fit's figures: hand length (mm), median RMS residual (mm), frames used, the
    markers' noise estimated by the fit (mm a coordinate)."""
    return (
        f"subject's hand fitted ({protocol} protocol): hand length {fit.hand_length * 1e3:.0f} mm, "
        f"residual median {float(np.median(fit.residual_mm)):.2f} mm over {len(fit.frames)} frames, "
        f"marker noise {fit.noise_mm:.2f} mm"
        + ("" if fit.success else " (poor fit: check the protocol and the labels)")
    )


def fit_protocol(capture, model, protocol, path=None, marker_height=MARKER_HEIGHT):
    """The subject's hand from ``capture`` by marker protocol ``protocol`` (a name of
    :data:`solver.PROTOCOLS`): :func:`solver.marker_protocol` on the capture's names (finger markers
    ``marker_height`` m above the skin), then
    :func:`solver.fit_subject` starting from ``model`` and :func:`solver.solve_ik` on the fitted model and
    marker set.  -> (SubjectFit, IKResult, issues: the fit's figures and issues, then the IK's, each said
    once).  IcapError naming the file (``path``, else the capture's source), the protocol and the markers
    when the capture lacks the protocol's markers or the fit fails."""
    where = path or capture.source
    try:
        assignment = marker_protocol(protocol, capture.marker_names, marker_height)
        fit = fit_subject(capture, assignment, model=model)
    except (IcapError, ValueError, np.linalg.LinAlgError) as e:  # the fit's own numerical failure too
        raise IcapError(
            f"{where}: {e} (capture markers: {', '.join(capture.marker_names[:12])}"
            f"{' ...' if len(capture.marker_names) > 12 else ''})"
        ) from None
    ik = solve_ik(fit.model, fit.marker_set, capture)
    said = {i.split(":")[0] for i in ik.issues}
    issues = [describe_subject(fit, assignment.protocol)]
    issues += [i for i in fit.issues if i.split(":")[0] not in said] + list(ik.issues)
    return fit, ik, issues


def load_take(
    path, model, setup=None, sensor_path=None, protocol=None, marker_height=MARKER_HEIGHT, **read_options
) -> Take:
    """Read a capture, solve IK for its markers and make contact tracks from its sensors.

    protocol: a marker protocol's name (:data:`solver.PROTOCOLS`, e.g. "glove"): the subject's hand is
    fitted to the capture first (:func:`fit_protocol`, finger markers ``marker_height`` m above the
    skin) and the IK solved on it; ``Take.subject`` is the fit (``.model``: the hand the take's θ and
    tracks are on) and the setup's marker set is not used.
    None: the setup's marker set, or the default hand's.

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
    fit, fitted = None, []
    if protocol:
        fit, ik, fitted = fit_protocol(capture, model, protocol, path, marker_height)
        model = fit.model
    else:
        ik = solve_ik(model, _marker_set(setup, model, capture, path, fitted), capture)
    tracks = contact_tracks(model, capture, setup.sensors, ik.theta, ik.root) if setup.sensors else []
    issues = list(capture.issues) + fitted + warn_issues(list(getattr(tracks, "issues", [])))
    return Take(
        capture=capture, ik=ik, tracks=list(tracks), setup=setup, issues=issues, subject=fit, protocol=protocol or ""
    )


def _marker_set(setup, model, capture, path, issues):
    """The setup's marker set, else the default hand's, named as the capture names its markers (a
    subject prefix, said in ``issues``); IcapError when the capture lacks its markers (for the default
    set: saying how to describe them or to fit the hand by a marker protocol)."""
    ms, prefixes = (setup.marker_set or default_marker_set(model)).with_prefixes(capture)
    if prefixes:
        issues.append(f"{path.name}: its markers carry the subject prefix {', '.join(map(repr, prefixes))}")
    try:
        return ms.check(model, capture)
    except IcapError as e:
        if setup.marker_set is not None:
            raise
        raise IcapError(
            f"{e}; these are the default hand's markers: import it with a Marker Protocol "
            f"({', '.join(PROTOCOLS)}) to fit the subject's hand to its markers (load_take(protocol=...), "
            f"batch --protocol), or describe its markers in a capture setup "
            f"{path.with_suffix('.json').name!r} beside it (its marker_set)"
        ) from None
