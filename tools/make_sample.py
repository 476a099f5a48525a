"""Write the shipped sample capture: an index finger of the default hand stroking a plate.

    .venv/bin/python tools/make_sample.py [--out icap_addon/data]

Simulated by solver.synthetic (quasi-static compliant finger, exact Coulomb friction, μ = 0.6) at
500 Hz for 1.6 s, with 0.02 mm marker noise and 5 mN / 0.05 mN·m sensor noise.  Writes
sample_stroke.c3d, sample_stroke_markers.csv, sample_stroke_ft.csv, sample_stroke.json (the capture
setup: plate sensor and marker set) and sample_stroke.truth.npz (θr, C, θ, forces).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import solver
from solver.spatial import make_transform
from solver.synthetic import simulate_quasistatic, stroke_take, write_capture

PLATE_HEIGHT = 0.01  # m: the sensor's measuring origin is 1 cm below the plate's top surface


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "icap_addon" / "data"))
    args = ap.parse_args()
    hand = solver.default_hand()
    t, theta_r, C, root, plate, proxy = stroke_take(hand)
    sim = simulate_quasistatic(hand, theta_r, C, plate, proxy, mu=0.6, root=root)
    if not sim.success:
        raise SystemExit(f"make_sample: simulation failed: {sim.message}")
    # The sensor sits centred under the stroke: a contact far from the sensor's axis turns normal-force
    # noise into centre-of-pressure error (δp = p δf_z / f_z).
    centre = np.nanmean(sim.point, axis=0)
    sensor_pose = make_transform(p=(centre[0], centre[1], plate.point[2] - PLATE_HEIGHT))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_capture(
        out / "sample_stroke",
        hand,
        solver.default_marker_set(hand),
        t,
        sim.theta,
        root,
        sim.force,
        sim.point,
        sensor_pose,
        PLATE_HEIGHT,
        rng=np.random.default_rng(2006),
        sigma_marker=2e-5,
        sigma_force=5e-3,
        sigma_torque=5e-5,
        truth=dict(
            times=t,
            theta_r=theta_r,
            compliance=C,
            theta=sim.theta,
            force=sim.force,
            point=sim.point,
            state=sim.state,
            root=root,
            plate_point=plate.point,
            plate_normal=plate.normal,
            proxy=proxy,
        ),
    )
    print(
        f"wrote {out / 'sample_stroke.c3d'}: {len(t)} frames, {sim.message}, peak normal force "
        f"{sim.force[:, 2].max():.2f} N"
    )


if __name__ == "__main__":
    main()
