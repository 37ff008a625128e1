"""Segmentation of a leg scan into pelvis, thigh, shank and foot by transition planes.

The planes follow the thesis (the method's model build):

- hip (pelvis-thigh): through RHJC, spanned by the RPER -> RHJC direction and the
  mid-ASIS -> mid-PSIS direction. Without RPER a virtual perineum point is used: on the
  midsagittal plane, below RHJC so that RPER -> RHJC rises laterally at
  ``ModelConfig.hip_plane_tilt_deg`` above the pelvis's mediolateral axis. The plane is
  mirrored about the midsagittal plane to cut the left thigh off the pelvis as well.
- hip_lateral (``ModelConfig.hip_lateral_plane``): the pelvis's transverse plane through
  RHJC, spanned by the mid-ASIS -> mid-PSIS direction and the pelvis's mediolateral axis.
  It meets the hip plane along the antero-posterior line through RHJC. The thigh lies
  below both planes and the pelvis above either: medially the oblique plane bounds the
  groin as the thesis cut it, laterally the transverse one keeps the lateral hip between
  the greater trochanter and the iliac crest (the pelvis surface a sensor at the subject's
  side sees) with the pelvis, where the oblique plane, 4-5 cm above RHJC at the skin, gave
  it to the thigh and its margin. The plane is its own mirror image (LHJC is RHJC
  mirrored), so it bounds the left thigh too. In the tracker it is the pelvis's only hip
  cut (the groin's points below it are dropped) and the thigh's second.
- knee (thigh-shank): through RKJC, containing the RKNE -> RKJC (mediolateral) direction and
  as perpendicular as that allows to the thigh's long axis RKJC -> RHJC.
- ankle (shank-foot): through RAJC, containing RANK -> RAJC and as perpendicular as that
  allows to the shank's long axis RAJC -> RKJC.
- navel: the pelvis is cut at the navel height, horizontally in the standing scan
  (perpendicular to the leg's line RAJC -> RHJC): through the NAVEL landmark when given,
  else through the point ``navel_height`` (or ``ModelConfig.pelvis_top_above_asis_m``)
  above mid-ASIS along the pelvis Y axis.

Points within the plane margins (``hip_plane_margin_m``, ``knee_plane_margin_m``,
``ankle_plane_margin_m``) on either side are dropped (on the pelvis side of the hip
planes: ``hip_plane_pelvis_margin_m``), as are the left leg (below the mirrored
hip plane, left of the midsagittal plane) and everything above the navel cut. Thigh and
shank points much farther from the bone line than the rest of their slice of the limb
(``ModelConfig.limb_radius_factor``: a hand resting on the thigh) are dropped as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legmocap.config import ModelConfig
from legmocap.geometry.rotations import unit
from legmocap.kinematics.landmarks import pelvis_frame
from legmocap.models.articulated import SEGMENTS

__all__ = [
    "DROPPED",
    "TransitionPlane",
    "transition_planes",
    "label_points",
    "left_thigh_mask",
    "voxel_average",
    "segment_axis",
    "orient_normals_outward",
    "radial_outliers",
    "drop_limb_outliers",
]

#: Label of points that belong to no segment (margins, left leg, above the navel).
DROPPED = -1


@dataclass(frozen=True)
class TransitionPlane:
    """A plane in the scan frame: ``normal . (x - point) > 0`` is the ``beyond`` side.

    name : hip, hip_left, knee, ankle, navel or midline; beyond / before : the region on the
    positive / negative side (a segment name, or ``trunk``, ``left_leg``, ``left_thigh``,
    ``left_shank``, ``left``, ``right``).
    """

    name: str
    point: np.ndarray  # (3,)
    normal: np.ndarray  # (3,) unit
    margin_m: float
    before: str
    beyond: str
    before_margin_m: float | None = None  # margin on the ``before`` side (None: margin_m)

    @property
    def margin_before_m(self) -> float:
        """Margin (m) on the ``before`` side of the plane."""
        return self.margin_m if self.before_margin_m is None else self.before_margin_m

    def signed_distance(self, points_m: np.ndarray) -> np.ndarray:
        """(n,) signed distance of points (n, 3), positive on the ``beyond`` side."""
        return (np.asarray(points_m, float) - self.point) @ self.normal


def _orth(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    axis = unit(axis)
    return unit(v - np.dot(v, axis) * axis)


def transition_planes(
    landmarks: dict[str, np.ndarray],
    centres: dict[str, np.ndarray],
    config: ModelConfig,
    navel_height: float | None = None,
) -> dict[str, TransitionPlane]:
    """The seven planes (hip, hip_left, knee, knee_left, ankle, navel, midline) in the scan
    frame (hip_left and knee_left: hip and knee mirrored about the midsagittal plane), and
    hip_lateral with ``config.hip_lateral_plane``.

    landmarks : name -> (3,) scan-frame landmarks (RPER and NAVEL optional);
    centres : RHJC, RKJC, RAJC (3,); navel_height : height (m) of the pelvis cut above
    mid-ASIS along the pelvis Y axis, used when there is no NAVEL landmark (default
    ``config.pelvis_top_above_asis_m``).
    """
    r_p, mid_asis = pelvis_frame(landmarks)
    x_p, y_p, z_p = r_p[:, 0], r_p[:, 1], r_p[:, 2]
    hjc, kjc, ajc = centres["RHJC"], centres["RKJC"], centres["RAJC"]
    mid_psis = 0.5 * (landmarks["RPSI"] + landmarks["LPSI"])

    if "RPER" in landmarks:
        per = np.asarray(landmarks["RPER"], float)
    else:
        lateral = max(float(np.dot(hjc - mid_asis, z_p)), 0.01)
        drop = lateral * np.tan(np.radians(config.hip_plane_tilt_deg))
        per = hjc - lateral * z_p - drop * y_p
    n_hip = unit(np.cross(unit(hjc - per), unit(mid_psis - mid_asis)))
    if np.dot(n_hip, kjc - hjc) < 0:
        n_hip = -n_hip
    # mirror image about the midsagittal plane (pelvis frame z -> -z)
    mirror = np.eye(3) - 2.0 * np.outer(z_p, z_p)
    lhjc = mid_asis + mirror @ (hjc - mid_asis)
    n_hip_left = mirror @ n_hip

    # the pelvis's transverse plane through RHJC (contains the AP line the hip plane has)
    n_lat = unit(np.cross(z_p, unit(mid_psis - mid_asis)))
    if np.dot(n_lat, kjc - hjc) < 0:
        n_lat = -n_lat

    n_knee = _orth(unit(hjc - kjc), landmarks["RKNE"] - kjc)
    n_knee = -n_knee  # toward the shank
    n_ankle = -_orth(unit(kjc - ajc), landmarks["RANK"] - ajc)  # toward the foot

    if "NAVEL" in landmarks:
        navel = np.asarray(landmarks["NAVEL"], float)
    else:
        h = config.pelvis_top_above_asis_m if navel_height is None else float(navel_height)
        navel = mid_asis + h * y_p
    # the cut is horizontal in the standing scan: perpendicular to the leg's RAJC -> RHJC
    # line (the pelvis's own Y axis tilts with the pelvis, about 10 degrees)
    up = unit(hjc - ajc)
    del x_p
    hip_m, pelvis_m = config.hip_plane_margin_m, config.hip_plane_pelvis_margin_m
    planes = {
        "hip": TransitionPlane("hip", hjc, n_hip, hip_m, "pelvis", "thigh", pelvis_m),
        "hip_left": TransitionPlane(
            "hip_left", lhjc, n_hip_left, hip_m, "pelvis", "left_leg", pelvis_m
        ),
        "knee": TransitionPlane("knee", kjc, n_knee, config.knee_plane_margin_m, "thigh", "shank"),
        "knee_left": TransitionPlane(
            "knee_left",
            mid_asis + mirror @ (kjc - mid_asis),
            mirror @ n_knee,
            config.knee_plane_margin_m,
            "left_thigh",
            "left_shank",
        ),  # fmt: skip
        "ankle": TransitionPlane(
            "ankle", ajc, n_ankle, config.ankle_plane_margin_m, "shank", "foot"
        ),
        "navel": TransitionPlane("navel", navel, up, 0.0, "pelvis", "trunk"),
        "midline": TransitionPlane("midline", mid_asis, z_p, 0.0, "left", "right"),
    }
    if config.hip_lateral_plane:  # its own mirror image: LHJC is RHJC's
        planes["hip_lateral"] = TransitionPlane(
            "hip_lateral", hjc, n_lat, hip_m, "pelvis", "thigh", pelvis_m
        )
    return planes


def label_points(points_m: np.ndarray, planes: dict[str, TransitionPlane]) -> np.ndarray:
    """Segment label per point, (n,) int: index into ``SEGMENTS`` or :data:`DROPPED`."""
    p = np.asarray(points_m, float)
    d = {name: plane.signed_distance(p) for name, plane in planes.items()}
    m = {name: plane.margin_m for name, plane in planes.items()}
    right = d["midline"] >= 0.0
    d_hip = np.where(right, d["hip"], d["hip_left"])
    above = d_hip < -planes["hip"].margin_before_m
    below = d["hip"] > m["hip"]
    if "hip_lateral" in planes:
        # the thigh below both planes, the pelvis above either (and above the transverse
        # one, its cut in the tracker: the groin's few points below it go)
        lat = d["hip_lateral"]
        above = (above | (lat < -planes["hip_lateral"].margin_before_m)) & (lat < 0.0)
        below &= lat > m["hip_lateral"]
    pelvis = above & (d["navel"] <= 0.0)
    leg = right & below
    thigh = leg & (d["knee"] < -m["knee"])
    below_knee = leg & (d["knee"] > m["knee"])
    shank = below_knee & (d["ankle"] < -m["ankle"])
    foot = below_knee & (d["ankle"] > m["ankle"])
    labels = np.full(len(p), DROPPED, dtype=np.int64)
    for k, mask in enumerate((pelvis, thigh, shank, foot)):
        labels[mask & (labels == DROPPED)] = k
    assert len(SEGMENTS) == 4
    return labels


def left_thigh_mask(points_m: np.ndarray, planes: dict[str, TransitionPlane]) -> np.ndarray:
    """(n,) bool: points of the left thigh, between the mirrored hip and knee planes (their
    margins dropped), left of the midsagittal plane."""
    p = np.asarray(points_m, float)
    hip, knee = planes["hip_left"], planes["knee_left"]
    mask = (
        (planes["midline"].signed_distance(p) < 0.0)
        & (hip.signed_distance(p) > hip.margin_m)
        & (knee.signed_distance(p) < -knee.margin_m)
    )
    if "hip_lateral" in planes:
        lat = planes["hip_lateral"]
        mask &= lat.signed_distance(p) > lat.margin_m
    return mask


def voxel_average(
    points_m: np.ndarray, normals: np.ndarray | None, voxel_size_m: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Average the points (and normals, renormalised) falling in each cubic voxel.

    points_m : (n, 3); normals : (n, 3) or None. Returns (m, 3) points and (m, 3) unit
    normals (or None), voxels in lexicographic order of their integer coordinates.
    """
    p = np.asarray(points_m, float)
    if len(p) == 0:
        return p.reshape(0, 3), None if normals is None else np.zeros((0, 3))
    keys = np.floor(p / voxel_size_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    n_vox = len(counts)

    def mean(values: np.ndarray) -> np.ndarray:
        out = np.zeros((n_vox, 3))
        for j in range(3):
            out[:, j] = np.bincount(inverse, weights=values[:, j], minlength=n_vox)
        return out

    centres = mean(p) / counts[:, None]
    if normals is None:
        return centres, None
    summed = mean(np.asarray(normals, float))
    length = np.linalg.norm(summed, axis=1)
    ok = length > 1e-9
    out_normals = np.zeros_like(summed)
    out_normals[ok] = summed[ok] / length[ok, None]
    return centres[ok], out_normals[ok]


def segment_axis(
    name: str, landmarks: dict[str, np.ndarray], centres: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """End points (a, b), each (3,), of a line inside segment ``name`` (for normal orientation).

    pelvis: a vertical line (pelvis Y) through the centre of the four iliac spines; thigh:
    RHJC-RKJC; shank: RKJC-RAJC; foot: mid(RHEE, RAJC) to mid(RMT1, RMT5).
    """
    if name == "pelvis":
        r_p, _ = pelvis_frame(landmarks)
        c = 0.25 * sum(landmarks[k] for k in ("RASI", "LASI", "RPSI", "LPSI"))
        return c - 0.2 * r_p[:, 1], c + 0.2 * r_p[:, 1]
    if name == "thigh":
        return centres["RHJC"], centres["RKJC"]
    if name == "shank":
        return centres["RKJC"], centres["RAJC"]
    if name == "foot":
        return 0.5 * (landmarks["RHEE"] + centres["RAJC"]), 0.5 * (
            landmarks["RMT1"] + landmarks["RMT5"]
        )
    raise KeyError(name)


def _outward(points_m: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((points_m - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return points_m - (a + t[:, None] * ab)


def orient_normals_outward(
    points_m: np.ndarray, normals: np.ndarray, axis: tuple[np.ndarray, np.ndarray], per_point: bool
) -> np.ndarray:
    """Normals (n, 3) flipped to point away from the segment's inner line ``axis``.

    per_point : flip each normal that points inward (estimated normals, whose sign is
    arbitrary); otherwise flip all of them only when most point inward (given normals,
    which are trusted to be consistent).
    """
    out = _outward(np.asarray(points_m, float), *axis)
    dots = np.sum(out * normals, axis=1)
    if per_point:
        return np.where(dots[:, None] < 0, -normals, normals)
    if len(dots) and np.mean(dots < 0) > 0.5:
        return -normals
    return np.asarray(normals, float).copy()


def radial_outliers(
    points_m: np.ndarray,
    axis: tuple[np.ndarray, np.ndarray],
    factor: float,
    slice_m: float = 0.02,
    iterations: int = 3,
) -> np.ndarray:
    """(n,) bool: points of a limb segment much farther from its bone line than the limb.

    The limb (thigh, shank) is a tube around the line ``axis`` (a, b). In slices of
    ``slice_m`` along it, a point is an outlier when its distance to the line exceeds
    ``factor`` times the slice's median distance (recomputed without the outliers,
    ``iterations`` times); slices beyond the line's ends use the radius of the nearest end
    slice. This removes a hand or forearm touching the thigh in the scan.
    """
    p = np.asarray(points_m, float)
    a, b = axis
    length = float(np.linalg.norm(b - a))
    w = (b - a) / length
    s = (p - a) @ w
    r = np.linalg.norm((p - a) - s[:, None] * w, axis=1)
    n_slices = max(int(np.ceil(length / slice_m)), 1)
    inner = np.clip(np.floor(s / slice_m).astype(np.int64), 0, n_slices - 1)
    outlier = np.zeros(len(p), bool)
    for _ in range(iterations):
        radius = np.full(n_slices, np.nan)
        for k in range(n_slices):
            sel = (inner == k) & ~outlier & (s >= 0) & (s <= length)
            if np.count_nonzero(sel) >= 10:
                radius[k] = np.median(r[sel])
        if np.all(np.isnan(radius)):
            return outlier
        idx = np.arange(n_slices)
        ok = ~np.isnan(radius)
        radius = np.interp(idx, idx[ok], radius[ok])
        new = r > factor * radius[inner]
        if np.array_equal(new, outlier):
            break
        outlier = new
    return outlier


def drop_limb_outliers(
    points_m: np.ndarray, labels: np.ndarray, centres: dict[str, np.ndarray], factor: float
) -> np.ndarray:
    """Labels (n,) with the thigh's and shank's :func:`radial_outliers` set to DROPPED.

    factor : ``ModelConfig.limb_radius_factor``; 0 keeps every point.
    """
    labels = np.array(labels, copy=True)
    if factor <= 0:
        return labels
    for name, ends in (("thigh", ("RHJC", "RKJC")), ("shank", ("RKJC", "RAJC"))):
        idx = np.flatnonzero(labels == SEGMENTS.index(name))
        if len(idx):
            out = radial_outliers(points_m[idx], (centres[ends[0]], centres[ends[1]]), factor)
            labels[idx[out]] = DROPPED
    return labels
