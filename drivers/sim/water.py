"""Underwater image formation for the renderer: attenuation and haze with range, blur, sensor noise.

The model is the usual single-scattering one (e.g. Schechner & Karpel 2005, eq. 1-3):
``I = J exp(-c r) + B (1 - exp(-c r))`` with ``J`` the clear image, ``r`` the range
along the pixel's ray (m), ``c`` the attenuation coefficient (1/m) and ``B`` the
veiling light; then a Gaussian blur (forward scatter and optics), the exposure's gain and
Gaussian sensor noise. Water attenuates red light about twice as fast as green (coastal
water: roughly 1.1, 0.5 and 0.7 per metre for red, green and blue, Jerlov types 1-3C): with
``attenuation_rgb_per_m`` the grey image's transmission is the luma-weighted sum of the three.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

log = logging.getLogger(__name__)


LUMA = (0.299, 0.587, 0.114)  # ITU-R BT.601 grey from red, green, blue


@dataclass(frozen=True)
class WaterOptions:
    """Water and sensor effects.

    Attributes
    ----------
    attenuation_per_m : float
        ``c``, 1/m: contrast falls to ``exp(-c r)`` at range ``r``.
    veiling_light : float
        ``B``, grey level 0..255 the image fades to with range.
    blur_sigma_px : float
        Gaussian blur, px (0: none).
    noise_sigma : float
        Additive Gaussian sensor noise, grey levels (0: none).
    attenuation_rgb_per_m : tuple of 3 floats or None
        Per-colour attenuation (red, green, blue), 1/m; when set it replaces
        ``attenuation_per_m``: the grey transmission is ``sum_k w_k exp(-c_k r)`` with the luma
        weights ``LUMA``.
    exposure_gain : float
        Signal scale of the exposure (1: nominal; a short exposure is below 1, so fewer grey
        levels carry the same sensor noise).
    """

    attenuation_per_m: float = 0.35
    veiling_light: float = 105.0
    blur_sigma_px: float = 1.0
    noise_sigma: float = 2.5
    attenuation_rgb_per_m: tuple[float, float, float] | None = None
    exposure_gain: float = 1.0

    def __post_init__(self):
        values = {n: getattr(self, n) for n in ("attenuation_per_m", "veiling_light", "blur_sigma_px",
                                                  "noise_sigma", "exposure_gain")}
        if self.attenuation_rgb_per_m is not None:
            if len(self.attenuation_rgb_per_m) != 3:
                raise ValueError("WaterOptions.attenuation_rgb_per_m needs 3 values (red, green, blue)")
            values.update({f"attenuation_rgb_per_m[{i}]": v
                           for i, v in enumerate(self.attenuation_rgb_per_m)})
        for name, v in values.items():
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"WaterOptions.{name} must be a finite number >= 0, got {v!r}")
        if self.exposure_gain <= 0:
            raise ValueError(f"WaterOptions.exposure_gain must be > 0, got {self.exposure_gain!r}")

    def transmission(self, range_m: np.ndarray) -> np.ndarray:
        """``exp(-c r)`` (or its luma-weighted colour sum) for ranges ``range_m`` (m), float32."""
        r = range_m.astype(np.float32)
        if self.attenuation_rgb_per_m is None:
            return np.exp(np.float32(-self.attenuation_per_m) * r)
        out = np.zeros_like(r)
        for w, c in zip(LUMA, self.attenuation_rgb_per_m, strict=True):
            out += np.float32(w) * np.exp(np.float32(-c) * r)
        return out


MURKY = WaterOptions(attenuation_per_m=0.45, veiling_light=110.0, blur_sigma_px=1.2, noise_sigma=3.0)
# Turbid coastal water under a short exposure: red 1.1, green 0.5, blue 0.7 per metre, strong
# backscatter, 1.2 px blur, sensor noise 6/255, 70 % of the nominal exposure.
TURBID = WaterOptions(attenuation_per_m=0.0, veiling_light=125.0, blur_sigma_px=1.2, noise_sigma=6.0,
                      attenuation_rgb_per_m=(1.1, 0.5, 0.7), exposure_gain=0.7)


def apply_water(
    image: np.ndarray, range_m: np.ndarray, water: WaterOptions, rng: np.random.Generator | None
) -> np.ndarray:
    """Apply ``water`` to a clear image.

    Parameters
    ----------
    image : numpy.ndarray (h, w) float32
        Clear grey image, 0..255.
    range_m : numpy.ndarray float32
        Range along each pixel's ray, m: (h, w), or a coarser grid of the same field of view
        (range is smooth; the transmission is then computed there and resized).
    water : WaterOptions
    rng : numpy.random.Generator or None
        Noise source (None: a fixed seed, so renders stay repeatable). The noise itself is
        drawn by OpenCV's (per-thread) generator, seeded from ``rng``: 5x faster than numpy's.

    Returns
    -------
    numpy.ndarray (h, w) float32, 0..255 (not yet clipped)
    """
    h, w = image.shape
    trans = water.transmission(range_m)
    if trans.shape != (h, w):
        trans = cv2.resize(trans, (w, h), interpolation=cv2.INTER_LINEAR)
    B = np.float32(water.veiling_light)
    out = (image - B) * trans + B
    if water.blur_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), water.blur_sigma_px)
    if water.exposure_gain != 1.0:
        out *= np.float32(water.exposure_gain)
    if water.noise_sigma > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        noise = np.empty((h, w), np.float32)
        cv2.randn(noise, 0.0, float(water.noise_sigma))
        out += noise
    return out
