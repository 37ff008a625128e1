"""Which errors the simulator adds, each switchable so its cost can be measured.

Presets (``effects_preset``):

``ideal``      nothing: exact z-depth of the mesh, quantised to 1 mm (uint16 mm is the format)
``clean``      the Kinect v2 sensor noise only (axial, lateral, flying pixels with the
               decoder's edge filter, grazing-angle dropouts, 0.5-4.5 m range)
``realistic``  everything: soft tissue, scan mismatch, landmark placement errors, the arm,
               multipath, motion smear, systematic depth offset, dropped and all-zero frames

Magnitudes and their sources are documented in ``docs/simulator.md``; values marked
[unverified] there are engineering guesses of the right order, not measurements.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from legmocap.errors import SimulationError

__all__ = ["SimEffects", "EFFECT_SWITCHES", "LEVELS", "effects_preset"]


@dataclass(frozen=True)
class SimEffects:
    """Switches (bool) and magnitudes of the simulator's error model."""

    # --- Kinect v2 sensor (the "clean" level) ---
    axial_noise: bool = True  # Fankhauser et al. 2015 sigma_z(z, theta)
    lateral_noise: bool = True  # sigma_L perpendicular to the ray
    flying_pixels: bool = True  # mixed foreground/background pixels at depth edges
    edge_filter: bool = True  # libfreenect2's edge-aware filter removes most of them
    grazing_dropout: bool = True  # no reading at grazing incidence
    range_clip: bool = True  # 0.5 - 4.5 m (libfreenect2 defaults)
    # --- realism (the "realistic" level) ---
    muscle_bulging: bool = False  # girth changes with joint angles
    wobbling_mass: bool = False  # soft tissue oscillating after fast motion
    skin_sliding: bool = False  # skin sliding over the bones near the joints
    scan_tissue_mismatch: bool = False  # the scan's soft tissue differs from the trials'
    scan_fusion_smoothing: bool = False  # a fused scan is smoothed
    landmark_error: bool = False  # a palpating person's placement error on the scan
    arm_occlusion: bool = False  # right arm hangs over the hip, swings before the thigh
    multipath: bool = False  # positive bias in concave corners (between legs, foot-floor)
    motion_smear: bool = False  # sequential sub-exposures blur fast edges
    depth_offset: bool = False  # systematic offset + "wiggling" error
    dropped_frames: bool = False  # frames lost on the way to the host
    zero_frame: bool = False  # one all-zero frame (a decoder glitch)

    # --- magnitudes ---
    lateral_sigma_m: float = 0.0016
    flying_pixel_probability: float = 0.5
    edge_filter_efficiency: float = 0.85
    grazing_start_deg: float = 72.0
    grazing_full_deg: float = 82.0
    min_depth_m: float = 0.5
    max_depth_m: float = 4.5
    bulge_m: float = 0.006
    wobble_m_per_g: float = 0.0015
    wobble_max_m: float = 0.015
    wobble_frequency_hz: float = 12.0
    wobble_damping: float = 0.3
    slide_m: float = 0.012
    scan_tissue_m: float = 0.003
    scan_smoothing_m: float = 0.003
    landmark_sigma_m: float = 0.004  # per tangent axis: mean error ~5 mm
    multipath_bias_m: float = 0.008
    multipath_length_m: float = 0.025
    smear_exposure_s: float = 0.02
    smear_threshold_m: float = 0.03
    offset_m: float = 0.008
    wiggle_amplitude_m: float = 0.002
    wiggle_period_m: float = 1.0
    dropped_frame_rate: float = 0.01

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: every boolean switch, in declaration order
EFFECT_SWITCHES: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(SimEffects) if f.type in (bool, "bool")
)
_SENSOR = ("axial_noise", "lateral_noise", "flying_pixels", "edge_filter", "grazing_dropout")
LEVELS: tuple[str, ...] = ("ideal", "clean", "realistic")


def effects_preset(level: str, **overrides: object) -> SimEffects:
    """The effects of a level (``LEVELS``), with optional field overrides."""
    if level == "ideal":
        base = SimEffects(**{k: False for k in EFFECT_SWITCHES if k != "range_clip"})
    elif level == "clean":
        base = SimEffects()
    elif level == "realistic":
        base = SimEffects(**{k: True for k in EFFECT_SWITCHES})
    else:
        raise SimulationError(f"unknown level {level!r} (use one of: {', '.join(LEVELS)})")
    unknown = set(overrides) - {f.name for f in dataclasses.fields(SimEffects)}
    if unknown:
        raise SimulationError(f"unknown simulator effect {sorted(unknown)[0]!r}")
    return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]
