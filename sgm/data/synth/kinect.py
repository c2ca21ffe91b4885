"""What a Kinect (v2, as in PROX) does to a depth map: the ``prox_like`` preset's depth model.

The exact rendered z-depth becomes a measured one:

* range: nothing under 0.5 m or beyond 4.5 m (the sensor's specified range) -> 0 (a hole);
* axial noise growing with the square of the distance, ``sigma(z) = 1.2 mm + 1.9 mm (z - 0.4)^2``
  (the Kinect axial-noise model of Nguyen et al., 3DIMPVT 2012);
* holes along depth edges (mixed pixels dropped; where a pixel and a neighbour differ by more
  than 5 % of the depth, the pixel is dropped with probability 0.6), the shadow of the IR
  emitter/camera baseline a registered depth map shows beside foreground objects;
* scattered dropouts (0.5 % of pixels) and a few elliptical blobs (dark or specular surfaces);
* quantisation to the PNG's unit, 1/8 mm.
"""

from __future__ import annotations

import numpy as np

MIN_M, MAX_M = 0.5, 4.5
EDGE_REL, EDGE_DROP = 0.05, 0.6
DROPOUT = 0.005
BLOBS = (1, 4)  # number of blobs per image, [lo, hi)
UNIT_M = 1.0 / 8000.0


def axial_sigma(z: np.ndarray) -> np.ndarray:
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def kinect_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Exact z-depth (H, W) metres -> Kinect-like measured depth (H, W) float32, 0 = hole."""
    z = np.asarray(depth, dtype=np.float64)
    h, w = z.shape
    out = z + rng.normal(0.0, 1.0, z.shape) * axial_sigma(z)
    hole = (z < MIN_M) | (z > MAX_M) | ~np.isfinite(z)
    edge = np.zeros_like(hole)
    e = np.abs(np.diff(z, axis=0)) > EDGE_REL * np.minimum(z[1:], z[:-1])  # between rows
    edge[1:] |= e
    edge[:-1] |= e
    e = np.abs(np.diff(z, axis=1)) > EDGE_REL * np.minimum(z[:, 1:], z[:, :-1])  # between columns
    edge[:, 1:] |= e
    edge[:, :-1] |= e
    hole |= edge & (rng.random(z.shape) < EDGE_DROP)
    hole |= rng.random(z.shape) < DROPOUT
    vv, uu = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(*BLOBS))):
        cu, cv = rng.uniform(0, w), rng.uniform(0, h)
        ru, rv = rng.uniform(0.01, 0.05) * w, rng.uniform(0.01, 0.05) * h
        hole |= ((uu - cu) / ru) ** 2 + ((vv - cv) / rv) ** 2 <= 1.0
    out = np.round(out / UNIT_M) * UNIT_M
    out[hole | (out <= 0)] = 0.0
    return out.astype(np.float32)
