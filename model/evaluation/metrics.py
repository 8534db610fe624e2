"""3D pose metrics on the H36M-17 joints, in millimetres (reference §7, paper Sec. 4.1).

- MPJPE: mean Euclidean joint error after aligning the pelvises (joint 0), weighted by
  ``joints_vis`` as the official code does.
- PA-MPJPE: the same after the best similarity (rotation, translation and scale; Procrustes),
  over all joints, visibility ignored (official).
- PCK@150: percentage of (visible) pelvis-aligned joints with error <= 150 mm.
- AUC: mean PCK over the 31 thresholds 0, 5, ..., 150 mm (the MPI-INF-3DHP convention; U-HMR
  has no PCK/AUC code), in percent. The comparison is ``<=`` so a perfect prediction scores 100.

Each view-instance counts once, against its own camera's ground truth. `MetricAccumulator`
sums over a dataset; its means weight every joint equally (the official code averages per-batch
means, which differs only in how a short last batch is weighted).
"""

from dataclasses import dataclass, field

import torch

from model.geometry.procrustes import procrustes_align

PELVIS = 0
M_TO_MM = 1000.0


def pelvis_aligned(joints: torch.Tensor) -> torch.Tensor:
    """(..., J, 3) -> the same with joint 0 moved to the origin."""
    return joints - joints[..., PELVIS:PELVIS + 1, :]


def joint_errors_mm(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-joint pelvis-aligned error: pred, gt (N, J, 3) metres -> (N, J) millimetres."""
    err: torch.Tensor = (pelvis_aligned(pred) - pelvis_aligned(gt)).norm(dim=-1)
    return err * M_TO_MM


def pa_joint_errors_mm(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-joint error after Procrustes with scale: (N, J, 3) metres -> (N, J) millimetres."""
    aligned = procrustes_align(pred.double(), gt.double()).to(pred.dtype)
    err: torch.Tensor = (aligned - gt).norm(dim=-1)
    return err * M_TO_MM


def pck_thresholds_mm(max_mm: float = 150.0, step_mm: float = 5.0) -> torch.Tensor:
    """The AUC thresholds 0, step, ..., max (inclusive), float64."""
    n = int(round(max_mm / step_mm))
    return torch.arange(n + 1, dtype=torch.float64) * step_mm


def pck(errors_mm: torch.Tensor, threshold_mm: float = 150.0,
        weight: torch.Tensor | None = None) -> float:
    """Percentage of joints with error <= threshold; errors (...), optional weight (...)."""
    w = torch.ones_like(errors_mm) if weight is None else weight.to(errors_mm.dtype)
    hit = (errors_mm <= threshold_mm).to(errors_mm.dtype)
    return float(100.0 * (hit * w).sum() / w.sum())


def auc(errors_mm: torch.Tensor, max_mm: float = 150.0, step_mm: float = 5.0,
        weight: torch.Tensor | None = None) -> float:
    """Mean PCK (percent) over the thresholds 0..max_mm in steps of step_mm."""
    return sum(pck(errors_mm, float(t), weight) for t in pck_thresholds_mm(max_mm, step_mm)) / (
        len(pck_thresholds_mm(max_mm, step_mm))
    )


@dataclass
class MetricAccumulator:
    """Running sums of the four metrics over many view-instances.

    Call `update` per batch of view-instances, then `summary`.
    """

    pck_threshold_mm: float = 150.0
    auc_max_mm: float = 150.0
    auc_step_mm: float = 5.0
    _err_sum: float = 0.0
    _vis_sum: float = 0.0
    _pa_sum: float = 0.0
    _pa_count: int = 0
    _pck_hits: float = 0.0
    _auc_hits: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.float64))
    _instances: int = 0

    def update(self, pred: torch.Tensor, gt: torch.Tensor, vis: torch.Tensor | None = None) -> None:
        """Add view-instances.

        Args:
            pred: (N, 17, 3) predicted joints in the view's camera frame, metres.
            gt: (N, 17, 3) ground truth, metres.
            vis: (N, 17) joint weights (``joints_vis``); all ones when None.
        """
        if pred.shape[0] == 0:
            return
        err = joint_errors_mm(pred.double(), gt.double())  # (N, J)
        w = torch.ones_like(err) if vis is None else vis.double()
        self._err_sum += float((err * w).sum())
        self._vis_sum += float(w.sum())
        pa = pa_joint_errors_mm(pred.double(), gt.double())
        self._pa_sum += float(pa.sum())
        self._pa_count += pa.numel()
        self._pck_hits += float(((err <= self.pck_threshold_mm) * w).sum())
        thresholds = pck_thresholds_mm(self.auc_max_mm, self.auc_step_mm)
        hits = ((err[..., None] <= thresholds) * w[..., None]).sum(dim=(0, 1))  # (T,)
        self._auc_hits = hits if self._auc_hits.numel() == 0 else self._auc_hits + hits
        self._instances += pred.shape[0]

    def summary(self) -> dict[str, float]:
        """``mpjpe_mm``, ``pa_mpjpe_mm``, ``pck`` (%), ``auc`` (%) and ``instances``."""
        if self._instances == 0 or self._vis_sum == 0:
            raise ValueError("MetricAccumulator.summary: no visible joints were added")
        return {
            "mpjpe_mm": self._err_sum / self._vis_sum,
            "pa_mpjpe_mm": self._pa_sum / self._pa_count,
            "pck": 100.0 * self._pck_hits / self._vis_sum,
            "auc": float(100.0 * self._auc_hits.mean() / self._vis_sum),
            "instances": float(self._instances),
        }
