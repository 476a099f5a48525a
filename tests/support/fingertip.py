"""A fingertip over a plate: the shared set-up of the pressing closed-form tests (synthesis, prior)."""

import numpy as np

import solver
from solver.spatial import make_transform, rotation_about_axis
from solver.synthetic import plate_mesh


def index_over_plate(hand, depth):
    """The index finger bent, the rest curled, the root turned by the index finger's splay (so that
    flexing the finger moves its tip along world x, one of the friction cone's directions), and a plate
    ``depth`` above the lowest point of the index tip's proxy (the posture ``depth`` into it).
    -> theta (n,), root (4, 4), proxy k, link, the tip's lowest point (3,), plate (V, F), its height z."""
    theta = np.zeros(hand.n)
    for name, v in (("index_proximal.flex", 0.5), ("index_middle.flex", 0.6), ("index_distal.flex", 0.3)):
        theta[hand.index(name)] = v
    for i, name in enumerate(hand.names):
        if name.endswith(".flex") and not name.startswith(("index", "palm")):
            theta[i] = 0.7 * hand.limits[i, 1]
    link, _ = solver.fingertips(hand)[1]
    k = max((k for k, p in enumerate(hand.proxies) if p.link == link), key=lambda k: hand.proxies[k].center[0])
    sph = hand.proxies[k]
    root = make_transform(rotation_about_axis([0, 0, 1], -np.radians(6.0)))
    c = solver.transform_points(solver.forward_kinematics(hand, theta, root)[link], sph.center)
    z = c[2] - sph.radius + depth
    V, F = plate_mesh(z, ((c[0] - 0.03, c[0] + 0.03), (c[1] - 0.012, c[1] + 0.012)))
    return theta, root, k, link, c - [0, 0, sph.radius], (V, F), z
