"""Approximate central model of a spherical-mirror catadioptric camera (Mičušík–Pajdla §5.1, ref. [32]).

Derivation (assumptions: the camera is far from the mirror compared with its radius, so its viewing
rays are parallel to the mirror axis, i.e. the orthographic limit; scene points are far compared
with the radius, which justifies a fictive projection centre at the sphere's centre):

Let the sphere of radius R (in image pixels: R is the radius of the sphere's silhouette in the
orthographic image) be centred at O, the z axis pointing from O towards the camera. The viewing ray
of an image point at radius r travels along d = (0, 0, -1) and meets the sphere at the point whose
outward normal n = (sin alpha, 0, cos alpha) has sin alpha = r / R. The law of reflection gives

    d' = d - 2 (d . n) n = (sin 2 alpha, 0, cos 2 alpha),

a ray at angle 2 alpha from the z axis, in the azimuth of the image point. Hence

    theta = 2 asin(r / R),   r = R sin(theta / 2),

with theta = 0 at the image centre (the ray back towards the camera, which the camera itself
occludes) and theta -> 180 deg at the silhouette (grazing rays). dtheta/dr = 2 / sqrt(R^2 - r^2),
dtheta/dR = -(r / R) dtheta/dr; Theorem 1 holds with R' = rho R. The real camera is noncentral: the
reflected ray leaves the mirror at distance up to R from O, so a scene point at distance D is seen
with an angular error of at most asin(R / D) (the caustic, Fig. 12); bundle adjustment with the
noncentral model removes it. The function is the equisolid one with f = R / 2. Frame as for
``paracatadioptric`` (z the mirror axis, no mirror flip).
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register


@register
class Spherical(BoundedModel):
    """theta = 2 asin(r / R); R > 0 px, the mirror radius in the image."""

    name = "spherical"
    family = "spherical"
    param_names = ("R",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        R = float(params[0])
        r = self.clamp(r, params)
        y = r / R
        th_r = 2.0 / (R * np.sqrt(np.maximum(1.0 - y * y, 1e-300)))
        return 2.0 * np.arcsin(y), th_r, (-y * th_r)[:, None]

    def r_limit(self, params) -> float:
        return float(params[0])

    def r_of_theta(self, theta, params, r_hint=None):
        theta = np.asarray(theta, float)
        valid = (theta >= 0) & (theta <= math.pi)
        return np.where(valid, float(params[0]) * np.sin(0.5 * theta), 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max, limit=math.pi + 1e-12)
        return np.array([r_max / math.sin(0.5 * theta_max)])
