"""Shared fixtures: small scenes built in Python."""

import copy
import warnings

import numpy as np
import pytest

import refdem


def pair_scene(restitution=0.5, ratio=50.0, gap=0.0, speed=1.0, friction=0.0, kt_over_kn=2 / 7, offset_y=0.0,
               dashpot_velocity="predicted", kn=1e4, omega=(0.0, 0.0), tangential_speed=0.0, scheme=None):
    """Two unit disks approaching head-on (or obliquely with ``offset_y``) in a big periodic box.

    ``scheme`` : [time].scheme (default: refdem's default, or "plain" for the half-step dashpot)."""
    if scheme is None:
        scheme = "plain" if dashpot_velocity == "half-step" else refdem.io.scene.DEFAULT_SCHEME
    raw = {
        "domain": {"size": [10.0, 10.0], "periodic": [True, True]},
        "particles": {
            "position": [[4.0, 5.0], [5.0 + gap, 5.0 + offset_y]],
            "velocity": [[0.5 * speed, 0.5 * tangential_speed], [-0.5 * speed, -0.5 * tangential_speed]],
            "angular_velocity": list(omega),
            "diameter": 1.0,
        },
        "contact": {"kn": kn, "restitution": restitution, "friction": friction,
                    "kt_over_kn": kt_over_kn if friction > 0 else 0.0},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": 1, "dashpot_velocity": dashpot_velocity, "scheme": scheme},
        "output": {"every": 1},
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return refdem.scene_from_dict(raw)


def packing_scene(n=500, area_fraction=0.5, friction=0.5, restitution=0.7, steps=1000, seed=1, speed=1.0,
                  every=100, gamma_n=None, kn=1e4, periodic=(True, True), extra=None):
    """A periodic box of bidisperse disks placed at random."""
    d_mean_area = 0.5 * (1.0 + 1.4**2) * np.pi / 4
    side = float(np.sqrt(n * d_mean_area / area_fraction))
    contact = {"kn": kn, "friction": friction, "kt_over_kn": 2 / 7 if friction > 0 else 0.0}
    if gamma_n is None:
        contact["restitution"] = restitution
    else:
        contact["gamma_n"] = gamma_n
    raw = {
        "domain": {"size": [side, side], "periodic": list(periodic)},
        "particles": {"count": n, "size_ratio": 1.4, "speed": speed, "seed": seed},
        "contact": contact,
        "time": {"dt_over_tc": 0.02, "steps": steps},
        "output": {"every": every},
    }
    if extra:
        for section, table in extra.items():
            raw.setdefault(section, {}).update(table)
    return refdem.scene_from_dict(copy.deepcopy(raw))
