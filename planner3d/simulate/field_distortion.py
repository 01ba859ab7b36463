"""The image intensifier's smooth *local* distortion: what no low-order global model captures.

On top of the global terms of ``intensifier`` (pincushion, S-distortion, transverse deflection),
a real image intensifier bends its image locally by a few tenths of a pixel: the input screen is
not a perfect sphere, the photocathode and the electron lenses are not perfectly uniform, and
the ambient magnetic field (the Earth's and the theatre's steel) is not uniform across the tube.
XMALab corrects it with a local weighted-mean grid for this reason. Part of it is fixed to the
tube (screen, electron optics), part follows the field and so changes with the C's orientation:
a little between the calibration and the target images of one pose (re-positioning), more
between the two poses.

Model: a smooth random vector field, a sample of a Gaussian random field with squared-exponential
covariance (correlation length ``correlation_px``) drawn by random Fourier features (Rahimi &
Recht 2007): d(x) = sum_k a_k cos(w_k . (x - c) + phase_k), w_k ~ N(0, I / l^2), the amplitude
vectors a_k (px) per pose being a_static_k + sum_j b_j a_field_jk with b the magnetic field in the
image frame (µT).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

#: Modes of the random Fourier feature sum (enough for a field that looks Gaussian, few enough to be cheap).
MODES = 16


@dataclass(frozen=True)
class LocalField:
    """One image's local distortion, a displacement of the ideal pixel (module docstring).

    Attributes:
        centre_px: (x, y) reference point c of the phases, px.
        wavevectors_rad_per_px: (K, 2) w_k, rad/px.
        phases_rad: (K,) phase_k, rad.
        amplitudes_px: (K, 2) a_k, px.
    """

    centre_px: tuple[float, float]
    wavevectors_rad_per_px: tuple[tuple[float, float], ...]
    phases_rad: tuple[float, ...]
    amplitudes_px: tuple[tuple[float, float], ...]

    def displacement(self, ideal_px: npt.ArrayLike) -> Array:
        """d(x) of ideal pixels (..., 2) -> (..., 2), px."""
        x = np.asarray(ideal_px, dtype=np.float64) - self.centre_px
        w = np.asarray(self.wavevectors_rad_per_px)
        waves = np.cos(x @ w.T + np.asarray(self.phases_rad))  # (..., K)
        return waves @ np.asarray(self.amplitudes_px)

    def to_json(self) -> dict:
        return {
            "centre_px": list(self.centre_px),
            "wavevectors_rad_per_px": [list(v) for v in self.wavevectors_rad_per_px],
            "phases_rad": list(self.phases_rad),
            "amplitudes_px": [list(v) for v in self.amplitudes_px],
            "equation": "d(x) = sum_k a_k cos(w_k . (x - c) + phase_k), x ideal px",
        }

    @classmethod
    def from_json(cls, data: dict) -> LocalField:
        return cls(
            tuple(float(v) for v in data["centre_px"]),
            tuple(tuple(float(c) for c in v) for v in data["wavevectors_rad_per_px"]),
            tuple(float(v) for v in data["phases_rad"]),
            tuple(tuple(float(c) for c in v) for v in data["amplitudes_px"]),
        )


@dataclass(frozen=True)
class LocalFieldBuild:
    """A tube's local distortion in every orientation (module docstring).

    Attributes:
        wavevectors_rad_per_px: (K, 2) w_k, rad/px.
        phases_rad: (K,) phase_k, rad.
        static_px: (K, 2) the part fixed to the tube (screen shape, electron optics), px.
        per_ut_px: (3, K, 2) the part per µT of field along image x, image y and the beam, px/µT.
    """

    wavevectors_rad_per_px: tuple[tuple[float, float], ...]
    phases_rad: tuple[float, ...]
    static_px: tuple[tuple[float, float], ...]
    per_ut_px: tuple[tuple[tuple[float, float], ...], ...]

    def for_field(
        self, centre_px: npt.ArrayLike, b_image_ut: npt.ArrayLike, drift_px: npt.ArrayLike | None = None
    ) -> LocalField:
        """The local field of one image whose tube sees the magnetic field ``b_image_ut`` (3,), µT.

        ``drift_px``: (K, 2) amplitudes added for this image alone (the tube's drift and hysteresis
        between the calibration and the target images: ``drift_amplitudes``), px.
        """
        a = np.asarray(self.static_px) + np.einsum(
            "j,jkc->kc", np.asarray(b_image_ut, dtype=np.float64), np.asarray(self.per_ut_px)
        )
        if drift_px is not None:
            a = a + np.asarray(drift_px, dtype=np.float64)
        return LocalField(
            tuple(float(v) for v in np.asarray(centre_px)),
            self.wavevectors_rad_per_px,
            self.phases_rad,
            tuple((float(x), float(y)) for x, y in a),
        )


def draw_local_build(
    rng: np.random.Generator,
    correlation_px: float = 200.0,
    static_rms_px: float = 0.22,
    field_rms_px: float = 0.25,
    field_ut: float = 26.0,
    modes: int = MODES,
) -> LocalFieldBuild:
    """A random tube: static part of ``static_rms_px`` and field part of ``field_rms_px`` at
    ``field_ut`` (vector RMS over the image, px), both with correlation length ``correlation_px``.

    With random Fourier features, E|d|^2 = sum_k |a_k|^2 / 2, so each amplitude component has
    variance rms^2 / K.
    """
    w = rng.normal(0.0, 1.0 / correlation_px, (modes, 2))
    phases = rng.uniform(0.0, 2 * np.pi, modes)
    static = rng.normal(0.0, static_rms_px / np.sqrt(modes), (modes, 2))
    # three field components of equal weight: |b| = field_ut gives field_rms_px on average
    per_ut = rng.normal(0.0, field_rms_px / (field_ut * np.sqrt(modes)), (3, modes, 2))
    as_tuple = lambda a: tuple(tuple(float(c) for c in row) for row in a)
    return LocalFieldBuild(
        as_tuple(w), tuple(float(p) for p in phases), as_tuple(static), tuple(as_tuple(m) for m in per_ut)
    )


def drift_amplitudes(rng: np.random.Generator, rms_px: float, modes: int = MODES) -> Array:
    """(K, 2) amplitudes of a drift of vector RMS ``rms_px`` on a build's own modes (as ``draw_local_build``)."""
    return rng.normal(0.0, rms_px / np.sqrt(modes), (modes, 2))
