"""Multi-view keypoint refinement: fit the shared body and every view's camera to 2D points.

Frames (those of `model.inference.predictor`): the body is SMPL's, posed with
``global_orient = I``; view v sees a body point X at ``X_cam = R_v (X - J0) + J0 + t_v``
(OpenCV axes: x right, y down, z forwards; J0 SMPL's root joint, which depends on the betas)
through a pinhole camera ``x = f X_cam_xy / X_cam_z + c`` in full-image pixels, f and c
given per view (the Predictor's full-image camera: translation from CLIFF's
``cam_crop_to_full`` for that focal; `bench/results/refinement.md` measures CLIFF's
``5000/256 * max(W, H)`` against the image diagonal as the focal, which fits better).

Objective of one request, over the betas, the 23 local body rotations and each fitted view's
rotation and translation (parametrised as in `model.refine.residuals`), starting from the
network's estimate:

    E = sum_v mean_k c_vk rho(|x_vk - x^_vk|^2 / s_v^2)            data, per fitted view
        + w_pose |d_pose|^2 + w_limit |limits(theta)|^2            body pose
        + w_betas |beta|^2 + w_dbetas |beta - beta0|^2             shape
        + sum_v w_orient |d_rot_v|^2 + w_transl |d_t_v|^2          cameras

``rho(e2) = sigma^2 e2 / (sigma^2 + e2)`` is Geman-McClure: quadratic near 0 and bounded by
sigma^2, so a wrong keypoint or a left/right swap pulls no harder than sigma; sigma falls
geometrically from ``robust_scale_start`` to ``robust_scale`` over the iterations. ``s_v`` is
the view's size (the person box side, or the extent of its confident keypoints) and
``mean_k`` the confidence-weighted mean, so every view counts the same and the priors weigh
less as views are added.

The solver is Levenberg-Marquardt with iteratively reweighted Geman-McClure (IRLS weights
``rho'(e2)``), the closed-form Jacobian and a trust region (`model.refine.solver`), for a fixed
number of iterations; each request's damping and normal equations are its own, in float64, so
its result does not depend on its batch; one whose objective did not fall keeps the network's
estimate. Before the iterations of ``swap_at`` each view's sides are chosen by the fit
(`model.refine.hypotheses`); after it the views the other views' body does not explain are
left out of it (`model.refine.consistency`).
"""

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import torch

from model.body.smpl import SMPL
from model.refine.body import KeypointBody
from model.refine.config import RefineConfig
from model.refine.consistency import leave_out_inconsistent
from model.refine.hypotheses import side_swaps
from model.refine.objective import Objective, median_error
from model.refine.priors import joint_limit_bounds
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, Problem, State, residuals
from model.refine.result import NOT_IMPROVED, REFINED, TOO_FEW_KEYPOINTS, Refinement
from model.refine.solver import Steps, levenberg_marquardt
from model.refine.world import WorldTargets, world_targets

__all__ = ["NOT_IMPROVED", "REFINED", "TOO_FEW_KEYPOINTS", "KeypointRefiner", "Refinement"]

@dataclass(frozen=True)
class _Setup:
    """One batch's fixed parts of the fit (float64, CPU)."""

    mask: torch.Tensor  # (B, V) bool real views
    conf: torch.Tensor  # (B, V, K) the targets' confidences at real views, 0 elsewhere
    num_keypoints: torch.Tensor  # (B, V) confident points per view
    fit: torch.Tensor  # (B, V) bool views whose camera is refined
    free: torch.Tensor  # (B, P) bool parameters that may move
    problem: Problem
    objective: Objective
    world: torch.Tensor | None  # (B, V, K, 3) the views' 3D points (the 3D term's), or None


@dataclass(frozen=True)
class _Solved:
    """Where Levenberg-Marquardt ended (before any revert to the network's estimate)."""

    state: State
    e2_before: torch.Tensor  # (B, V, K) squared normalised residuals at the start
    e2: torch.Tensor  # (B, V, K) at the end
    loss_before: torch.Tensor  # (B,) of the consistent views
    loss_after: torch.Tensor  # (B,)
    iterations: int
    confident: torch.Tensor  # (B, V, K) bool confident points (the sides as chosen)
    swapped: torch.Tensor  # (B, V) bool some side group was swapped
    inconsistent: torch.Tensor  # (B, V) bool views left out of the shared body


class KeypointRefiner:
    """Fits the network's estimate to multi-view 2D keypoints (see the module docstring).

    Args:
        body: the body model the network's estimate is posed with.
        regressor: (K, M) vertex weights mapping the body's vertices to the K target points
            (e.g. ``body.h36m_regressor`` for H36M-17 joints).
        config: iterations, robust scale and prior weights.
        point_weights: (K,) in (0, 1], how much each target point counts in the data term
            (e.g. how precisely a detector places it); they weight the confident points but do
            not decide which points are confident (that is the confidence alone). None: 1.
        sides: ``(flip, groups)``, each (K,) int: the index of each point's left/right mirror
            and the side group it goes with (-1: none), for `RefineConfig.swap_at`
            (`model.refine.hypotheses`); None: the sides are taken as given.
        world_pairs: ``(pairs, torso)``: (M, 2) int rows (a, b) of the bones of the weak 3D
            term and (M,) bool those of the torso, for the upright prior (`model.refine.world`,
            `RefineConfig.world_weight`, ``upright_weight``); None: neither.
    """

    def __init__(self, body: SMPL, regressor: torch.Tensor,
                 config: RefineConfig | None = None,
                 point_weights: torch.Tensor | None = None,
                 sides: tuple[torch.Tensor, torch.Tensor] | None = None,
                 world_pairs: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        self.config = config or RefineConfig()
        self.points = KeypointBody(body, regressor)
        k = int(regressor.shape[0])
        self.point_weights = (torch.ones(k, dtype=torch.float64) if point_weights is None
                              else point_weights.detach().to("cpu", torch.float64).reshape(k))
        self.sides = None if sides is None else (sides[0].to(torch.int64).reshape(k),
                                                 sides[1].to(torch.int64).reshape(k))
        self.world_pairs = None if world_pairs is None else (world_pairs[0].to(torch.int64),
                                                             world_pairs[1].to(torch.bool))
        self.limit_lo, self.limit_hi = joint_limit_bounds()

    @property
    def num_points(self) -> int:
        """K, the number of target points."""
        return self.points.num_points

    @torch.no_grad()
    def project(self, betas: torch.Tensor, body_pose: torch.Tensor,
                global_orient: torch.Tensor, translation: torch.Tensor, focal: torch.Tensor,
                principal_point: torch.Tensor) -> torch.Tensor:
        """(B, V, K, 2) full-image pixels of the target points (shapes as `refine`), in the
        dtype and on the device of `betas` (computed in float64 on the CPU)."""
        b, v = global_orient.shape[:2]
        f64 = torch.float64

        def cpu(x: torch.Tensor) -> torch.Tensor:
            return x.detach().to("cpu", f64)

        problem = Problem(pose0=cpu(body_pose), rot0=cpu(global_orient), t0=cpu(translation),
                          focal=cpu(focal), center=cpu(principal_point),
                          size=torch.ones(b, v, dtype=f64), fit=torch.ones(b, v, dtype=f64),
                          target=torch.zeros(b, v, self.num_points, 2, dtype=f64))
        res = residuals(self.points, problem, self._zero_state(cpu(betas), b, v))
        return res.to(betas.device, betas.dtype)

    @staticmethod
    def _zero_state(betas: torch.Tensor, b: int, v: int) -> State:
        zeros = torch.zeros(b, v, 3, dtype=betas.dtype)
        return State(torch.zeros(b, 23, 3, dtype=betas.dtype), betas, zeros, zeros.clone())

    def refine(
        self,
        betas: torch.Tensor,
        body_pose: torch.Tensor,
        global_orient: torch.Tensor,
        translation: torch.Tensor,
        focal: torch.Tensor,
        principal_point: torch.Tensor,
        view_mask: torch.Tensor,
        keypoints_2d: torch.Tensor,
        confidence: torch.Tensor,
        box_size: torch.Tensor | None = None,
        world: torch.Tensor | None = None,
        consistency_scale: torch.Tensor | None = None,
    ) -> Refinement:
        """Refine a batch of requests.

        Args:
            betas: (B, 10) the network's shape.
            body_pose: (B, 23, 3, 3) the network's local rotations.
            global_orient: (B, V, 3, 3) the network's root orientation in each camera.
            translation: (B, V, 3) the network's full-image camera translation t_v, metres.
            focal: (B, V) focal length, full-image pixels.
            principal_point: (B, V, 2) principal point, full-image pixels.
            view_mask: (B, V) bool, True for real views.
            keypoints_2d: (B, V, K, 2) target points, full-image pixels.
            confidence: (B, V, K) in [0, 1]; 0 = missing.
            box_size: (B, V) the person's size in pixels (e.g. the crop box side) that
                normalises the residuals; None takes the extent of the confident keypoints.
            world: (B, V, K, 3) each view's 3D points in the target order, camera axes
                (non-finite: none), for the weak 3D term; None: none.
            consistency_scale: (B, V) each view's factor on its consistency threshold
                (`model.refine.consistency.threshold_scale`); None: 1.

        Returns:
            `Refinement`, in the dtype and on the device of `betas` (the fit itself runs in
            float64 on the CPU).
        """
        start = time.perf_counter()
        device, dtype = betas.device, betas.dtype

        def cpu(x: torch.Tensor) -> torch.Tensor:
            return x.detach().to("cpu", torch.float64)

        with torch.no_grad():
            out = self._refine(cpu(betas), cpu(body_pose), cpu(global_orient),
                               cpu(translation), cpu(focal), cpu(principal_point),
                               view_mask.detach().to("cpu", torch.bool), cpu(keypoints_2d),
                               cpu(confidence), None if box_size is None else cpu(box_size),
                               None if world is None else cpu(world),
                               None if consistency_scale is None else cpu(consistency_scale))
        changes: dict[str, Any] = {"time_ms": 1000.0 * (time.perf_counter() - start)}
        for f in dataclasses.fields(out):
            value = getattr(out, f.name)
            if isinstance(value, torch.Tensor):
                changes[f.name] = value.to(device, dtype if value.is_floating_point() else None)
        return dataclasses.replace(out, **changes)

    def _refine(self, betas: torch.Tensor, body_pose: torch.Tensor,
                global_orient: torch.Tensor, translation: torch.Tensor, focal: torch.Tensor,
                principal_point: torch.Tensor, view_mask: torch.Tensor,
                keypoints_2d: torch.Tensor, confidence: torch.Tensor,
                box_size: torch.Tensor | None, world: torch.Tensor | None = None,
                consistency_scale: torch.Tensor | None = None) -> Refinement:
        b, v = view_mask.shape
        k = self.num_points
        if keypoints_2d.shape != (b, v, k, 2) or confidence.shape != (b, v, k):
            raise ValueError(f"keypoints_2d (B, V, K, 2) and confidence (B, V, K) with "
                             f"(B, V, K) = {(b, v, k)}: got {tuple(keypoints_2d.shape)} and "
                             f"{tuple(confidence.shape)}")
        setup = self._setup(betas, body_pose, global_orient, translation, focal,
                            principal_point, view_mask, keypoints_2d, confidence, box_size)
        cfg = self.config
        if self.world_pairs is not None and (cfg.world_weight > 0 and world is not None
                                             or cfg.upright_weight > 0):  # the 3D terms
            seen = world if world is not None and cfg.world_weight > 0 else math.nan
            world = torch.where(setup.mask[..., None, None], seen,
                                torch.full((b, v, k, 3), math.nan, dtype=torch.float64))
            setup = dataclasses.replace(setup, world=world, objective=setup.objective.with_world(
                self._world(setup, setup.conf, world)))
        solved = self._solve(setup, consistency_scale)
        return self._result(setup, solved, global_orient, translation)

    def _setup(self, betas: torch.Tensor, body_pose: torch.Tensor,
               global_orient: torch.Tensor, translation: torch.Tensor, focal: torch.Tensor,
               principal_point: torch.Tensor, view_mask: torch.Tensor,
               keypoints_2d: torch.Tensor, confidence: torch.Tensor,
               box_size: torch.Tensor | None) -> _Setup:
        """The batch's fixed parts: which points are confident, which views are fitted, each
        view's size, the problem and the objective (shapes as `refine`)."""
        cfg = self.config
        b, v = view_mask.shape
        f64 = torch.float64
        mask = view_mask.bool()
        betas0 = betas.to(f64)
        t0 = torch.where(mask[..., None], translation.to(f64),
                         torch.tensor([0.0, 0.0, 1.0], dtype=f64))
        target = torch.where(mask[..., None, None], keypoints_2d.to(f64), 0.0)
        conf = confidence.to(f64).clamp(0.0, 1.0) * mask[..., None]
        conf = torch.where(target.isfinite().all(dim=-1), conf, 0.0).nan_to_num(0.0)
        target = target.nan_to_num(0.0, 0.0, 0.0)
        confident = conf >= cfg.min_confidence  # (B, V, K)
        num_kp = confident.sum(dim=-1)  # (B, V)
        fit = mask & (num_kp >= cfg.min_keypoints)  # (B, V) views whose camera is refined
        if box_size is None:
            lo = torch.where(confident[..., None], target, math.inf).amin(dim=-2)
            hi = torch.where(confident[..., None], target, -math.inf).amax(dim=-2)
            size = torch.where(num_kp >= 2, (hi - lo).amax(dim=-1), 1.0)  # (B, V)
        else:
            size = box_size.to(f64)
        size = torch.where(mask & size.isfinite(), size, 1.0).clamp_min(1.0)
        problem = Problem(
            pose0=body_pose.to(f64),
            rot0=torch.where(mask[..., None, None], global_orient.to(f64),
                             torch.eye(3, dtype=f64)),
            t0=torch.cat([t0[..., :2], t0[..., 2:].clamp_min(1e-3)], dim=-1),
            focal=torch.where(mask, focal.to(f64), 1.0),
            center=principal_point.to(f64) * mask[..., None],
            size=size, target=target, fit=fit.to(f64),
        )  # fmt: skip
        weight = self._weights(conf, problem.fit)
        # parameters that can move: the body where some view is fitted, fitted views' cameras
        free = torch.cat([fit.any(dim=1, keepdim=True).expand(b, NUM_BODY_PARAMS),
                          fit[..., None].expand(b, v, NUM_VIEW_PARAMS).flatten(1)], dim=1)
        objective = Objective(self.points, cfg, problem, weight, betas0,
                              (self.limit_lo, self.limit_hi))
        return _Setup(mask, conf, num_kp, fit, free, problem, objective, None)

    def _weights(self, conf: torch.Tensor, fit: torch.Tensor) -> torch.Tensor:
        """(B, V, K) data weights: confidence x point weight of the confident points of the
        fitted views `fit` (B, V), normalised to a mean per view."""
        confident = conf >= self.config.min_confidence
        weight = (conf ** self.config.confidence_power * confident * fit[..., None]
                  * self.point_weights)  # (B, V, K)
        return weight / weight.sum(dim=-1, keepdim=True).clamp_min(1e-12)

    def _world(self, setup: _Setup, conf: torch.Tensor, world: torch.Tensor) -> WorldTargets:
        """The weak 3D terms of the confident points `conf` of the fitted views."""
        cfg = self.config
        assert self.world_pairs is not None
        confident = (conf >= cfg.min_confidence) & setup.fit[..., None]
        return world_targets(world, conf, confident, *self.world_pairs[:1], cfg.world_weight,
                             cfg.world_scale, self.world_pairs[1], cfg.upright_weight)

    def _solve(self, setup: _Setup, scale: torch.Tensor | None = None) -> _Solved:
        """Levenberg-Marquardt from the network's estimate (the zero state), IRLS at a robust
        scale falling geometrically over the fixed number of iterations (`model.refine.solver`),
        each view's sides chosen before the iterations of `RefineConfig.swap_at`; then the
        inconsistent views left out (`scale` (B, V): the factors on their thresholds)."""
        cfg = self.config
        objective = setup.objective
        b, v = setup.mask.shape
        iterations = cfg.iterations
        sigmas = [cfg.robust_scale_start * (cfg.robust_scale / cfg.robust_scale_start)
                  ** (i / max(iterations - 1, 1)) for i in range(iterations)]
        zero = self._zero_state(objective.betas0, b, v)
        state, conf = zero, setup.conf
        damping = torch.full((b,), cfg.damping, dtype=torch.float64)
        swaps = {i for i in cfg.swap_at if 0 <= i < iterations} if self.sides else set()
        cuts = sorted({0, iterations} | swaps)
        target = setup.problem.target
        steps = Steps(state, *self._value(objective, state), damping) if not sigmas else None
        for start, end in zip(cuts, cuts[1:], strict=False):
            if start in swaps:
                target, conf, objective = self._choose_sides(setup, state, sigmas[start])
            steps = levenberg_marquardt(objective, state, setup.free, sigmas[start:end],
                                        damping, cfg.max_step_rad)
            state, damping = steps.state, steps.damping
        assert steps is not None
        bad, check, steps = leave_out_inconsistent(objective, steps, setup.fit, setup.free,
                                                   cfg, self.sides, scale)
        e2_before, prior_before = self._value(objective, zero)
        confident = (conf >= cfg.min_confidence) & setup.mask[..., None]
        swapped = (target != setup.problem.target).any(dim=-1).any(dim=-1) & setup.mask
        return _Solved(steps.state, e2_before, steps.e2,
                       check.data(e2_before, cfg.robust_scale) + prior_before,
                       check.data(steps.e2, cfg.robust_scale) + steps.prior, iterations,
                       confident, swapped, bad)

    @staticmethod
    def _value(objective: Objective, state: State) -> tuple[torch.Tensor, torch.Tensor]:
        system = objective.linear_system(state, None)
        return system.e2, system.prior

    def _choose_sides(self, setup: _Setup, state: State, sigma: float
                      ) -> tuple[torch.Tensor, torch.Tensor, Objective]:
        """The targets, confidences and objective with each view's sides as `state` explains
        them better (`model.refine.hypotheses.choose_sides`), from the keypoints as given."""
        assert self.sides is not None
        problem = setup.problem
        projected = (residuals(self.points, problem, state) * problem.size[..., None, None]
                     + problem.target)
        flip = self.sides[0]
        swap = side_swaps(problem.target, setup.conf, projected, problem, self.point_weights,
                          *self.sides, sigma)
        # the sides of a request with too few fitted views are taken as given
        swap &= (setup.fit.sum(dim=1) >= self.config.swap_min_views)[:, None, None]
        target = torch.where(swap[..., None], problem.target[:, :, flip], problem.target)
        conf = torch.where(swap, setup.conf[:, :, flip], setup.conf)
        objective = setup.objective.with_parts(
            dataclasses.replace(problem, target=target), self._weights(conf, problem.fit))
        if setup.world is not None:  # the 3D points' sides go with the 2D points'
            world = torch.where(swap[..., None], setup.world[:, :, flip], setup.world)
            objective = objective.with_world(self._world(setup, conf, world))
        return target, conf, objective

    def _result(self, setup: _Setup, solved: _Solved, global_orient: torch.Tensor,
                translation: torch.Tensor) -> Refinement:
        """The refined estimate where the objective fell, the network's elsewhere, and the
        diagnostics."""
        f64 = torch.float64
        problem, fit, mask = setup.problem, setup.fit, setup.mask
        b, v = mask.shape
        improved = (fit.any(dim=1) & (solved.loss_after < solved.loss_before)
                    & solved.loss_after.isfinite())
        keep = improved[:, None]
        view_applied = fit & keep
        state = solved.state
        scale = problem.size[..., None]
        before = median_error(solved.e2_before.sqrt() * scale, solved.confident)
        after = median_error(torch.where(keep[..., None], solved.e2, solved.e2_before).sqrt()
                             * scale, solved.confident)
        reasons = tuple(
            tuple(REFINED if bool(view_applied[i, j]) else
                  (TOO_FEW_KEYPOINTS if not bool(fit[i, j]) else NOT_IMPROVED)
                  for j in range(v) if bool(mask[i, j]))
            for i in range(b)
        )
        return Refinement(
            betas=torch.where(keep, state.betas, setup.objective.betas0),
            body_pose=torch.where(keep[..., None, None], state.body_pose(problem),
                                  problem.pose0),
            global_orient=torch.where(view_applied[..., None, None],
                                      state.global_orient(problem), global_orient.to(f64)),
            translation=torch.where(view_applied[..., None], state.translation(problem),
                                    translation.to(f64)),
            body_applied=improved,
            view_applied=view_applied,
            num_keypoints=setup.num_keypoints.to(torch.int64),
            error_before_px=before,
            error_after_px=after,
            loss_before=solved.loss_before,
            loss_after=solved.loss_after,
            consistent=mask & ~solved.inconsistent,
            sides_swapped=solved.swapped & keep,
            reasons=reasons,
            iterations=solved.iterations,
            time_ms=0.0,  # set by `refine`
        )

