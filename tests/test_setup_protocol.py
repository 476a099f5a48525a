"""load_take with a marker protocol (issue 14): the subject's hand fitted to a glove recording read
from a file, the take's θ on that hand; refusals name the file, the protocol and the markers."""

from dataclasses import replace

import numpy as np
import pytest

import solver
from solver.io import write_trc
from solver.markerset import marker_positions
from solver.setup import load_take, protocol_choices

from support.glove_subjects import glove_take


@pytest.fixture(scope="module")
def glove_file(tmp_path_factory):
    """A 0.22 m glove subject (far from the default 0.19 m hand) written as an OpenSim TRC."""
    cap, model, theta, _ = glove_take(0.22, 3, swap=None, frames=600)
    path = tmp_path_factory.mktemp("protocol") / "glove.trc"
    write_trc(path, cap)
    return path, cap, model


def test_a_take_by_protocol_is_solved_on_the_fitted_hand(glove_file):
    path, cap, _ = glove_file
    take = load_take(path, solver.default_hand(), protocol="glove")
    fit = take.subject
    assert fit is not None and take.protocol == "glove"
    assert fit.hand_length == pytest.approx(0.22, rel=0.03)
    # θ and root re-made into marker positions on the fitted hand land on the file's markers ...
    x = marker_positions(fit.model, fit.marker_set, take.ik.theta, take.ik.root)
    col = [list(take.capture.marker_names).index(n) for n in fit.marker_set.names]
    d = np.linalg.norm(x - take.capture.markers[:, col], axis=-1)
    assert np.nanmedian(d) < 1e-3, f"{np.nanmedian(d) * 1e3:.2f} mm"
    # ... and those θ on the default hand (the markers at its nominal places) do not
    x0 = marker_positions(solver.default_hand(), fit.marker_set, take.ik.theta, take.ik.root)
    assert np.nanmedian(np.linalg.norm(x0 - take.capture.markers[:, col], axis=-1)) > 5 * np.nanmedian(d)
    said = "; ".join(take.issues)
    assert "hand length 2" in said and "residual median" in said
    assert sum(i.startswith("the markers do not determine") for i in take.issues) == 1  # said once


def test_missing_protocol_markers_are_refused_naming_file_protocol_and_markers(tmp_path, glove_file):
    _, cap, _ = glove_file
    keep = [k for k, n in enumerate(cap.marker_names) if n != "ring_middle"]
    less = replace(cap, marker_names=[cap.marker_names[k] for k in keep], markers=cap.markers[:, keep])
    path = tmp_path / "nine_fingers.trc"
    write_trc(path, less)
    with pytest.raises(solver.IcapError, match=r"nine_fingers\.trc: marker protocol 'glove'.*ring_middle"):
        load_take(path, solver.default_hand(), protocol="glove")
    with pytest.raises(solver.IcapError, match="unknown marker protocol 'mitten'; known: glove, dorsal_clusters"):
        load_take(path, solver.default_hand(), protocol="mitten")


def test_without_a_protocol_the_glove_file_is_refused_pointing_at_the_protocols(glove_file):
    path, _, _ = glove_file
    with pytest.raises(solver.IcapError, match=r"glove\.trc: the capture has no marker named .*Marker Protocol"):
        load_take(path, solver.default_hand())


def test_protocol_choices_describe_each_template_by_its_own_markers():
    choices = protocol_choices()
    assert [c[0] for c in choices] == list(solver.PROTOCOLS)
    for name, label, text in choices:
        t = solver.PROTOCOLS[name]
        assert text.startswith(f"{len(t)} markers: {sum(b == 'palm' for b in t.values())} on the back")
        assert label and label[0].isupper()
