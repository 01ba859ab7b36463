"""Families of simulated theatres: what real theatres vary and the planner must not be tuned to.

Each family is a ``TheatreSettings`` that differs from today's simulator (``"today"``) in one
kind of cause, so that a figure measured on every family shows which cause the planner is
tuned to; ``"worst"`` combines them.

- Local intensifier fields (``local-*``): the tube's smooth local distortion with correlation
  lengths of 50-250 px and vector RMS up to 0.5 px, different per view (its part that follows the
  magnetic field) and drifting a little between the calibration and the target images.
- Re-positioning (``reposition``): twice today's spread, the rotations about axes 300 mm from the
  C's pivot.
- Image formation (``imaging-*``): focal-spot blur, scatter, a harder display curve, a quarter of
  the dose, annotation burned into the field; stored at 8 or 12 bit.
"""

from __future__ import annotations

from dataclasses import replace

from planner3d.errors import PlannerError
from planner3d.simulate.intensifier import VideoChain
from planner3d.simulate.theatre import TheatreSettings

#: Modes of the random Fourier features for the families' local fields (more than today's 16, so
#: that a short correlation length still looks like a Gaussian field over the whole image).
FAMILY_MODES = 64


def _local(correlation_px: float, rms_px: float, drift_px: float) -> TheatreSettings:
    """A local field of vector RMS ``rms_px`` (half fixed to the tube, half following the field)."""
    half = rms_px / 2**0.5
    return TheatreSettings(
        local_correlation_px=correlation_px,
        local_static_rms_px=half,
        local_field_rms_px=half,
        local_modes=FAMILY_MODES,
        local_drift_rms_px=drift_px,
    )


_REPOSITION = dict(
    reposition_orbital_sd_deg=0.5, reposition_mm=1.6, reposition_angulation_sd_deg=0.2, reposition_axis_offset_mm=300.0
)
_IMAGING = VideoChain(photons_per_px=1500.0, blur_sigma_px=1.6, gamma=0.45, scatter_fraction=0.35, text_in_field=True)

#: Family name -> its theatre (module docstring).
FAMILIES: dict[str, TheatreSettings] = {
    "today": TheatreSettings(),
    "local-short": _local(50.0, 0.25, 0.03),
    "local-mid": _local(120.0, 0.4, 0.05),
    "local-long": _local(250.0, 0.5, 0.05),
    "reposition": TheatreSettings(**_REPOSITION),
    "imaging-8bit": TheatreSettings(chain=_IMAGING),
    "imaging-12bit": TheatreSettings(chain=replace(_IMAGING, output_bits=12)),
    "worst": replace(_local(120.0, 0.5, 0.05), chain=_IMAGING, **_REPOSITION),
}


def family_settings(name: str, adc_bits: int = 10) -> TheatreSettings:
    """The theatre of family ``name`` with an ``adc_bits`` read-out.

    Raises:
        PlannerError: an unknown family (the known ones are named).
    """
    if name not in FAMILIES:
        raise PlannerError(f"unknown simulated family {name!r} (expected one of {', '.join(FAMILIES)})")
    return replace(FAMILIES[name], adc_bits=adc_bits)
