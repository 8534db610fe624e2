"""`RefineConfig`: every setting of the keypoint refinement, with its default and its reason.

The weights are relative to the data term, a per-view mean of the robust reprojection cost
in units of the view's size (a residual of 1 = the size of the person's box).
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class RefineConfig:
    """Keypoint refinement of the network's estimate (`model.refine.fit.KeypointRefiner`)."""

    iterations: int = 8  # Levenberg-Marquardt steps (fixed: the same work for every request)
    damping: float = 1e-2  # initial LM damping (x the Hessian's diagonal), per request
    max_step_rad: float = 1.0  # trust region: a step turning any rotation more is scaled down
    min_confidence: float = 0.3  # a keypoint counts as confident from this confidence on
    confidence_power: float = 1.0  # a confident point weighs confidence ** this
    min_keypoints: int = 6  # a view with fewer confident keypoints keeps the network's camera
    robust_scale: float = 0.04  # Geman-McClure sigma at the end, fraction of the view's size
    robust_scale_start: float = 0.2  # sigma at the first step (annealed geometrically)
    pose_weight: float = 3e-4  # squared local rotation change of each body joint, rad^2
    orient_weight: float = 1e-3  # squared change of each view's root rotation, rad^2
    translation_weight: float = 1e-4  # squared image shift (box sizes) and log-depth change
    betas_weight: float = 1e-4  # squared betas (their prior is N(0, 1))
    betas_change_weight: float = 1e-3  # squared change of the betas
    limit_weight: float = 1.0  # squared rotation beyond the joint limits, rad^2
    # left/right: before these iterations each view's arms, legs and face take the side
    # (as given or swapped) the current fit explains better (`model.refine.hypotheses`)
    swap_at: tuple[int, ...] = ()
    swap_min_views: int = 1  # ... in requests of at least this many fitted views
    # consistency (`model.refine.consistency.leave_out_inconsistent`): each fitted view is held
    # out (the body refitted to the other views, then the view's camera alone to it); a view
    # whose held-out residuals' `consistency_quantile` (fraction of the view's size) exceeds
    # its request's threshold is inconsistent and left out of the shared body
    consistency_quantile: float = 0.75
    # the thresholds of requests of `consistency_min_views`, one more, ... fitted views (the
    # last for any more); (): no view is judged
    consistency_thresholds: tuple[float, ...] = ()
    consistency_min_views: int = 3  # judged from this many fitted views in a request on
    # each judged view's threshold scaled by its evidence (`model.refine.consistency.
    # threshold_scale`), each (exponent, reference) and (0.0, 1.0) unused: x (d / ref) ** -e for
    # the disagreement d (mm) of its single-view body with the fused one, x ((1 - s) / ref) ** e
    # for the keypoint model's pose score s and for its person detector's score
    consistency_disagreement: tuple[float, float] = (0.0, 1.0)
    consistency_pose_score: tuple[float, float] = (0.0, 1.0)
    consistency_detector_score: tuple[float, float] = (0.0, 1.0)
    consistency_body_iterations: int = 2  # steps of the body without the held-out view
    consistency_camera_iterations: int = 2  # steps of the held-out view's camera alone
    reject_iterations: int = 4  # steps of each of the two refits after a rejection
    # the weak 3D term (`model.refine.world`): bones along the keypoint model's own 3D points
    world_weight: float = 0.0  # its weight relative to the data term (0: off)
    world_scale: float = 0.3  # Geman-McClure scale of a bone's unit-direction error
    upright_weight: float = 0.0  # the torso upright in each image (x of its unit bones; 0: off)
    # BlazePose's points moved by this x their view's pitch-dependent shift before the fit
    # (`model.keypoints.pitch_correction`, from the network's root orientation; 0: off); read
    # by `model.inference.refinement.KeypointStage`, for the joint map's points only
    keypoint_correction: float = 0.0
