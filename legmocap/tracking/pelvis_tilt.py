"""The pelvis's tilt from its own data: a second fit after each frame's articulated fit.

The articulated fit places the pelvis where the leg's joint centres put it. The model's
hip centre comes from a regression on four palpated landmarks, and its knee hinge from two
more. Their errors (5 mm per landmark on the simulator) open a gap between the leg's true
joint and the model's, which grows with the hip's rotation. The pelvis is the least
observed segment (one lateral view, its far side never seen), so it is what gives way: it
tilts. Realistic flex90, medium body, seed 0: 9.6 deg at 90 deg of hip flexion. Fitted on
its own data alone, from that fit or from the truth, the same pelvis finds its tilt within
0.6 deg (``docs/tracking.md``, "Measurements (session 19)").

So each frame's pelvis is fitted once more with the leg's data out of the fit
(``ModelIndex.pelvis_only``): 6 DOF, with the frame's priors (temporal, yaw anchor, held
tilt), and a spring from its hip centre to the leg's of weight
``pelvis_refit_hip_spring / (2 sin(theta / 2))^2``. A hip centre misplaced by e opens a
gap of ``|R e - e| = 2 sin(theta / 2) |e|`` at a hip rotation theta from the scan pose, so
the spring holds standing frames and lets deep ones go. Of that fit only the tilt (the
turn about the pelvis's Z axis) is kept, applied about the leg's hip centre with the leg
held in place (:func:`chain.turn_pelvis_about_hip`). The list and yaw stay the articulated
fit's: the pelvis's own data do not determine them (small body: 9-15 deg of yaw off).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from legmocap.config import TrackConfig
from legmocap.geometry.camera import CameraIntrinsics
from legmocap.geometry.rotations import matrix_to_rotvec, rot_zxy, rotvec_to_matrix
from legmocap.models.articulated import ArticulatedModel
from legmocap.tracking.chain import hip_centre_m, turn_pelvis_about_hip
from legmocap.tracking.closest import ModelIndex
from legmocap.tracking.lm import SolveResult, solve_lm
from legmocap.tracking.terms import FrameData

__all__ = ["refit_pelvis_tilt", "hip_spring_weight"]

#: smallest 2 sin(theta / 2) of the spring's weight (theta about 3 deg)
MIN_GAP_FACTOR = 0.05


def hip_spring_weight(model: ArticulatedModel, q: np.ndarray, weight: float) -> float:
    """The refit's spring weight at q: ``weight / (2 sin(theta / 2))^2``, theta the angle of
    the hip's rotation (q[6:9]) from the scan pose's."""
    R = rot_zxy(*q[6:9]).T @ rot_zxy(*model.q_scan[6:9])
    theta = math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    return weight / max(2.0 * math.sin(theta / 2.0), MIN_GAP_FACTOR) ** 2


def _near_pelvis(frame: FrameData, index: ModelIndex, q: np.ndarray,
                 config: TrackConfig) -> FrameData:  # fmt: skip
    """The frame with only the data points that could match the pelvis at q (within
    ``max_correspondence_m`` of its model's bounding sphere): the refit's others match the
    leg, whose matches weigh nothing, so they only cost time."""
    pts = index.segments[0].points
    centre = pts.mean(axis=0)
    radius = float(np.sqrt(np.max(np.sum((pts - centre) ** 2, axis=1))))
    centre_m = rotvec_to_matrix(q[3:6]) @ centre + q[0:3]
    near = (
        np.sum((frame.points - centre_m) ** 2, axis=1)
        <= (radius + config.max_correspondence_m) ** 2
    )
    return replace(frame, points=frame.points[near])


def refit_pelvis_tilt(
    model: ArticulatedModel,
    index: ModelIndex,
    frame: FrameData,
    res: SolveResult,
    config: TrackConfig,
    intrinsics: CameraIntrinsics,
    q_pred: np.ndarray | None = None,
    q_anchor: np.ndarray | None = None,
    tilt_ref_rotvec: np.ndarray | None = None,
) -> SolveResult:
    """``res`` (the frame's articulated fit) with the pelvis's tilt fitted again on the
    pelvis's own data (see module docstring). The fit statistics stay the articulated
    fit's; q_pred, q_anchor, tilt_ref_rotvec: the priors of that fit (``solve_lm``)."""
    q = np.asarray(res.q, float)
    hip_m = hip_centre_m(model, q)
    spring = config.pelvis_refit_hip_spring
    free = np.zeros(len(q), bool)
    free[:6] = True
    near = _near_pelvis(frame, index, q, config)
    own = solve_lm(
        model, index.pelvis_only, near, q, config, intrinsics, q_pred, free=free,
        max_iterations=config.pelvis_refit_iterations, q_anchor=q_anchor,
        tilt_ref_rotvec=tilt_ref_rotvec,
        hip_spring=(hip_m, hip_spring_weight(model, q, spring)) if spring > 0 else None,
    )  # fmt: skip
    turn = matrix_to_rotvec(rotvec_to_matrix(q[3:6]).T @ rotvec_to_matrix(own.q[3:6]))
    return replace(res, q=turn_pelvis_about_hip(model, q, float(turn[2])))
