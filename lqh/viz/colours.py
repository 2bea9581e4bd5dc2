"""The colour code of every picture lqh draws (the figures and the app).

A field or displacement magnitude runs blue to red (jet) from 0 to the
picture's largest value; vertices where it is *exactly* zero are light grey,
and where it is negative (a fourth-order overshoot) purple. Handles are red
points, fixed vertices blue points.

Polyscope interpolates a scalar quantity per pixel through a colour scale, so
the three bands share one scale, :data:`CMAP` over :data:`CMAP_RANGE`:
:func:`field_values` maps each vertex value into its band and
:func:`cmap_image` is the scale itself, as an image polyscope loads.

>>> field_values([-1.0, 0.0, 0.5, 2.0], vmax=1.0).tolist()
[-0.05, -0.02, 0.5, 1.0]
>>> tuple(int(c) for c in cmap_image()[0, -1])      # the top of jet is dark red
(128, 0, 0)
"""
from __future__ import annotations

import numpy as np

ZERO_GREY = np.array([0.80, 0.80, 0.80])
MESH_GREY = np.array([0.80, 0.80, 0.80])
HANDLE_RED = (0.90, 0.05, 0.05)
FIXED_BLUE = (0.10, 0.25, 0.95)


def jet(t):
    """The jet colormap (blue, cyan, yellow, red) of ``t`` in [0, 1], as (n, 3) floats."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)[..., None]
    return np.clip(1.5 - np.abs(4.0 * t - np.array([3.0, 2.0, 1.0])), 0.0, 1.0)


NEG_PURPLE = np.array([0.62, 0.30, 0.78])
CMAP = "lqh_jet_zero"
_BAND = 0.02                            # width of the grey and purple bands below 0 on the colour scale
CMAP_RANGE = (-3 * _BAND, 1.0)


def cmap_image(n=1060):
    """The colour scale polyscope interpolates per pixel: purple (u < 0), grey (u == 0), then jet over (0, 1].

    A vertex value is mapped by :func:`field_values` into one of the three
    bands, so the boundary of the exactly-zero region is drawn as a sharp
    line across the triangles instead of a blur between vertex colours.
    """
    s = np.linspace(CMAP_RANGE[0], CMAP_RANGE[1], n)
    c = jet(np.clip(s, 0.0, 1.0))
    c[s < 0] = ZERO_GREY
    c[s < -2 * _BAND] = NEG_PURPLE
    return (np.repeat(c[None], 8, axis=0) * 255).round().astype(np.uint8)


def field_values(values, vmax, zero_grey=True):
    """Scalar values for :data:`CMAP`: v/vmax where v > 0, the grey band where v == 0, purple where v < 0."""
    v = np.asarray(values, dtype=np.float64)
    t = v / vmax if vmax > 0 else np.zeros_like(v)
    out = np.clip(t, 0.0, 1.0)
    if zero_grey:
        out[v == 0] = -_BAND
    out[v < 0] = -2.5 * _BAND
    return out

