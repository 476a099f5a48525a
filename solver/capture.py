"""One type for every capture file: marker motion on one clock, analog channels (force sensors) on another.

Units are SI (metres, seconds; analog channels in the units the file states, listed per channel);
time is axis 0; a missing marker sample is NaN.  Readers live in :mod:`solver.io`; this module only
holds the data, checks it, and puts two streams on one clock (§3.2: motion and force are captured in
sync; an explicit offset covers streams recorded apart).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import NamedTuple

import numpy as np
import scipy.signal

from .errors import IcapError

__all__ = ["Capture", "Event", "ModelOutput", "analog_channels", "combine", "lowpass", "resample_analog"]


class Event(NamedTuple):
    """A labelled instant of the recording: ``time`` in seconds on the clock of ``Capture.times``;
    ``context`` is the side or channel it belongs to ("Left", "Right", "" when the file gives none)."""

    label: str
    time: float
    context: str = ""


class ModelOutput(NamedTuple):
    """A value a modelling program stored among a C3D file's points (a joint angle, force, moment,
    power): ``values`` (T, 3) (a Nexus output of c < 3 components: (T, c)) in the file's own ``unit``
    (deg, N, N.mm, W, ...; never converted to metres), NaN where invalid; ``kind`` is its C3D type
    ("ANGLE", "FORCE", "MOMENT", "POWER", ...; "" when the file does not say)."""

    values: np.ndarray
    kind: str
    unit: str = ""


@dataclass
class Capture:
    """A capture: markers (T, m, 3) at ``rate`` on ``times`` (T,), analog (Ta, k) at ``analog_rate``.

    ``analog_start`` is the time of analog sample 0 on the same clock as ``times``.  ``skeleton`` and
    ``channels`` hold a BVH hierarchy and its raw motion channels (T, c) when the file was a BVH
    (``markers`` are then the joints' world positions).  ``meta`` keeps what else the file said
    (units, force-platform parameters); ``issues`` lists problems found in the data (flat-lined
    channels, ...), each naming the file and channel.  ``events`` are :class:`Event` (label, time (s),
    context), sorted by time; ``model_outputs`` maps a name to a :class:`ModelOutput` (POINT entries that
    are not marker positions: angles, forces, moments, powers), kept apart from ``markers``.
    """

    times: np.ndarray
    rate: float
    marker_names: tuple = ()
    markers: np.ndarray = None
    analog_names: tuple = ()
    analog: np.ndarray = None
    analog_rate: float = 0.0
    analog_units: tuple = ()
    analog_start: float = 0.0
    source: str = ""
    meta: dict = field(default_factory=dict)
    issues: list = field(default_factory=list)
    skeleton: object = None
    channels: np.ndarray = None
    events: list = field(default_factory=list)
    model_outputs: dict = field(default_factory=dict)

    def __post_init__(self):
        src = self.source or "capture"
        self.times = np.asarray(self.times, dtype=float).reshape(-1)
        T = len(self.times)
        self.marker_names = tuple(self.marker_names)
        m = len(self.marker_names)
        self.markers = np.full((T, m, 3), np.nan) if self.markers is None else np.asarray(self.markers, float)
        if self.markers.shape != (T, m, 3):
            raise IcapError(f"{src}: markers have shape {self.markers.shape}, expected ({T}, {m}, 3)")
        if T > 1 and not np.all(np.diff(self.times) > 0):
            k = int(np.argmin(np.diff(self.times) > 0))
            raise IcapError(
                f"{src}: times are not strictly increasing (frame {k + 1}: {self.times[k + 1]} after {self.times[k]})"
            )
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise IcapError(f"{src}: frame rate {self.rate} is not a positive number")
        self.analog_names = tuple(self.analog_names)
        k = len(self.analog_names)
        self.analog = np.zeros((0, k)) if self.analog is None else np.asarray(self.analog, float)
        if self.analog.ndim != 2 or self.analog.shape[1] != k:
            raise IcapError(f"{src}: analog has shape {self.analog.shape}, expected (samples, {k})")
        if len(self.analog) and not (np.isfinite(self.analog_rate) and self.analog_rate > 0):
            raise IcapError(f"{src}: analog rate {self.analog_rate} is not a positive number")
        self.analog_units = tuple(self.analog_units) if self.analog_units else ("",) * k
        if len(self.analog_units) != k:
            raise IcapError(f"{src}: {len(self.analog_units)} analog units for {k} channels")

    @property
    def analog_times(self):
        """(Ta,) time of each analog sample on the motion clock."""
        return self.analog_start + np.arange(len(self.analog)) / self.analog_rate if len(self.analog) else np.zeros(0)

    def _column(self, names, name, kind):
        try:
            return names.index(name)
        except ValueError:
            listed = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
            raise IcapError(f"{self.source or 'capture'}: no {kind} named {name!r} (it has {listed})") from None

    def marker(self, name):
        """(T, 3) positions of one marker; ValueError naming the file if there is no such marker."""
        return self.markers[:, self._column(self.marker_names, name, "marker")]

    def channel(self, name):
        """(Ta,) samples of one analog channel; ValueError naming the file if there is none."""
        return self.analog[:, self._column(self.analog_names, name, "analog channel")]


def lowpass(x, rate, cutoff):
    """x (T, ...) low-passed along time at ``cutoff`` Hz by a zero-phase Butterworth filter (order 2 run
    forward and back: no lag, −6 dB at the cutoff); returned as given when it has fewer than 20
    samples or the cutoff is not below the Nyquist frequency ``rate / 2``.  NaN-free x."""
    if len(x) < 20 or cutoff >= 0.5 * rate:
        return x
    return scipy.signal.sosfiltfilt(scipy.signal.butter(2, cutoff, fs=rate, output="sos"), x, axis=0)


def analog_channels(capture, names):
    """(Ta, len(names)) selected analog channels, in the order given."""
    return np.stack([capture.channel(n) for n in names], axis=1)


def resample_analog(capture, names=None):
    """Analog channels on the motion clock: ``(T, k)``, anti-aliased.

    When the analog rate is a rational multiple up/down of the motion rate with small terms (2000 Hz
    analog at 500 Hz motion: 1/4; 1200 Hz: 5/12) the channels are resampled to the motion rate by a
    zero-phase polyphase FIR (scipy.signal.resample_poly's Kaiser window, the ends extended along a
    line); otherwise they are filtered at the motion Nyquist frequency and interpolated linearly.
    Motion frames outside the analog span get NaN (a motion time within a thousandth of a sample of
    the span's end, a clock's round-off, is inside).
    """
    data = capture.analog if names is None else analog_channels(capture, names)
    if len(data) == 0:
        raise IcapError(f"{capture.source or 'capture'}: no analog samples to resample")
    t_a = capture.analog_times
    ratio = Fraction(capture.analog_rate / capture.rate).limit_denominator(_MAX_TERM)
    if capture.analog_rate < capture.rate:
        # Motion faster than analog: nothing to anti-alias, interpolate.
        filtered, t_f = data, t_a
    elif (
        abs(float(ratio) * capture.rate - capture.analog_rate) < 1e-9 * capture.analog_rate
        and max(ratio.numerator, ratio.denominator) <= _MAX_TERM
    ):
        up, down = ratio.denominator, ratio.numerator
        filtered = scipy.signal.resample_poly(data, up, down, axis=0, padtype="line") if down > 1 else data
        t_f = t_a[0] + np.arange(len(filtered)) * down / (up * capture.analog_rate)
        inside = t_f <= t_a[-1] + SPAN_EPS / capture.analog_rate  # resample_poly's last may lie past the data
        filtered, t_f = filtered[inside], t_f[inside]
    else:
        sos = scipy.signal.butter(8, 0.8 * capture.rate / 2, fs=capture.analog_rate, output="sos")
        filtered, t_f = scipy.signal.sosfiltfilt(sos, data, axis=0), t_a
    eps = SPAN_EPS / capture.analog_rate
    at = np.where(np.abs(capture.times - t_f[-1]) < eps, t_f[-1], capture.times)
    at = np.where(np.abs(at - t_f[0]) < eps, t_f[0], at)
    out = np.empty((len(capture.times), data.shape[1]))
    for j in range(data.shape[1]):
        out[:, j] = np.interp(at, t_f, filtered[:, j], left=np.nan, right=np.nan)
    return out


_MAX_TERM = 64  # the largest up and down of a rational rate ratio resampled by resample_poly
SPAN_EPS = 1e-3  # analog samples: a time this close to an end of the analog span is inside it (round-off)


def combine(motion, sensor, time_offset=0.0, min_overlap=0.5):
    """The markers of ``motion`` with the analog channels of ``sensor`` on one clock.

    ``time_offset`` (s) is added to the sensor's times (sensor sample at t was recorded at motion time
    t + offset).  ValueError naming both files when the spans overlap less than ``min_overlap`` of the
    motion span.  Where the sensor covers only part of the motion, the motion frames outside its span
    are cut (forces are never made up), said in the issues.
    """
    s_times = sensor.analog_times if len(sensor.analog) else sensor.times
    rate = sensor.analog_rate if len(sensor.analog) else sensor.rate
    start = s_times[0] + time_offset
    end = s_times[-1] + time_offset
    lo, hi = max(start, motion.times[0]), min(end, motion.times[-1])
    span = motion.times[-1] - motion.times[0]
    if hi <= lo or (span > 0 and (hi - lo) < min_overlap * span):
        raise IcapError(
            f"{sensor.source} (t = {start:.3f} to {end:.3f} s with offset {time_offset} s) and "
            f"{motion.source} (t = {motion.times[0]:.3f} to {motion.times[-1]:.3f} s) do not overlap "
            f"enough ({max(hi - lo, 0):.3f} s in common)"
        )
    eps = SPAN_EPS / rate
    keep = (motion.times >= start - eps) & (motion.times <= end + eps)
    issues = list(motion.issues) + list(sensor.issues)
    if not keep.all():
        kept = motion.times[keep]
        issues.append(
            f"{sensor.source} covers t = {start:.3f} to {end:.3f} s of the motion's {motion.times[0]:.3f} to "
            f"{motion.times[-1]:.3f} s: the take is cut to frames {np.flatnonzero(keep)[0]}.."
            f"{np.flatnonzero(keep)[-1]} (t = {kept[0]:.3f} to {kept[-1]:.3f} s), where it has forces"
        )
        motion = _frames(motion, keep)
    return replace(
        motion,
        analog_names=sensor.analog_names,
        analog=sensor.analog,
        analog_rate=rate,
        analog_units=sensor.analog_units,
        analog_start=start,
        source=f"{motion.source} + {sensor.source}",
        issues=issues,
    )


def _frames(capture, keep):
    """The motion frames ``keep`` (T,) bool of a capture without analog channels: times, markers, model
    outputs, a BVH's channels, the per-frame arrays of ``meta`` (a 6DOF body's rotations); events
    inside the kept span."""
    T = len(capture.times)
    t = capture.times[keep]
    outputs = {k: replace(v, values=v.values[keep]) for k, v in capture.model_outputs.items()}
    events = [e for e in capture.events if t[0] <= e.time <= t[-1]]
    return replace(
        capture,
        times=t,
        markers=_kept(capture.markers, keep, T),
        channels=_kept(capture.channels, keep, T),
        meta=_kept(capture.meta, keep, T),
        model_outputs=outputs,
        events=events,
    )


def _kept(v, keep, T):
    """``v`` with the frames ``keep`` (T,) bool where it is per frame (an array of T rows, or a dict of
    such, nested); anything else as it is."""
    if isinstance(v, np.ndarray) and v.ndim and len(v) == T:
        return v[keep]
    return {k: _kept(x, keep, T) for k, x in v.items()} if isinstance(v, dict) else v
