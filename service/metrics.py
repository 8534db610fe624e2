"""Prometheus metrics, in a registry per app (so several apps in one process stay apart).

Average formed batch = ``uhmr_batch_views_sum / uhmr_batch_views_count`` views (Triton's
inferences / executions).
"""

from collections.abc import Mapping
from dataclasses import dataclass, field

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, Info, ProcessCollector

_LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)
_SIZE_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)
_RATIO_BUCKETS = (0.25, 0.5, 0.67, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 4.0)


@dataclass
class Metrics:
    """The service's metrics; every name starts with ``uhmr_``."""

    registry: CollectorRegistry = field(default_factory=CollectorRegistry)

    def __post_init__(self) -> None:
        r = self.registry
        # process_cpu_seconds_total, process_resident_memory_bytes, process_open_fds, ...
        ProcessCollector(registry=r)
        # uhmr_service_info{version, weights, checkpoint, checkpoint_sha256, trained_on,
        # precision} 1: what this process serves (filled in once the model is loaded).
        self.service_info = Info("uhmr_service", "what this process serves", registry=r)
        self.requests = Counter(
            "uhmr_requests", "POST /reconstruct requests by HTTP status", ["status"], registry=r)
        self.rejections = Counter(
            "uhmr_rejections", "requests refused, by reason", ["reason"], registry=r)
        self.queue_views = Gauge("uhmr_queue_depth_views", "views waiting in the queue",
                                 registry=r)
        self.queue_requests = Gauge("uhmr_queue_depth_requests", "requests waiting in the queue",
                                    registry=r)
        self.batch_views = Histogram("uhmr_batch_views", "views per forward pass",
                                     buckets=_SIZE_BUCKETS, registry=r)
        self.batch_requests = Histogram("uhmr_batch_requests", "requests per forward pass",
                                        buckets=_SIZE_BUCKETS, registry=r)
        self.queue_wait = Histogram("uhmr_queue_wait_seconds",
                                    "time from admission to the start of the request's batch",
                                    buckets=_LATENCY_BUCKETS, registry=r)
        self.compute = Histogram("uhmr_compute_seconds", "forward pass and read-out per batch",
                                 buckets=_LATENCY_BUCKETS, registry=r)
        self.request_seconds = Histogram("uhmr_request_seconds",
                                         "POST /reconstruct, body received to response ready",
                                         buckets=_LATENCY_BUCKETS, registry=r)
        self.batch_failures = Counter("uhmr_batch_failures", "forward passes that raised",
                                      registry=r)
        # admission (service.admission): work in flight from first byte to answer
        self.inflight = Gauge("uhmr_inflight_requests_by_stage",
                              "admitted requests by stage (receiving, decoding, queue, "
                              "responding)", ["stage"], registry=r)
        self.waiting_requests = Gauge("uhmr_waiting_requests", "requests waiting at the door for "
                                      "room in flight (bodies unread)", registry=r)
        self.inflight_requests = Gauge("uhmr_inflight_requests", "admitted requests in flight",
                                       registry=r)
        self.inflight_views = Gauge("uhmr_inflight_views", "views of the requests in flight",
                                    registry=r)
        self.inflight_bytes = Gauge("uhmr_inflight_bytes", "request bytes in flight",
                                    registry=r)
        self.running_views = Gauge("uhmr_running_views", "views in the forward pass now running",
                                   registry=r)
        self.expired = Counter("uhmr_expired", "requests dropped before a stage because their "
                               "deadline passed or their client left", ["stage", "reason"],
                               registry=r)
        # the forecast (service.forecast): stage costs, its error, the work admitted
        self.stage_cost = Gauge("uhmr_stage_cost_seconds", "the forecast's CPU seconds per "
                                "view (per request for mesh and respond), by stage", ["stage"],
                                registry=r)
        self.stage_wall = Gauge("uhmr_stage_wall_per_cpu", "the wall seconds a stage's thread "
                                "took per CPU second of it, by stage (the forecast's pool "
                                "bounds)", ["stage"], registry=r)
        self.forecast_seconds = Counter("uhmr_forecast_seconds", "CPU seconds planned for the "
                                        "stages requests then ran, by stage", ["stage"],
                                        registry=r)
        self.measured_seconds = Counter("uhmr_measured_seconds", "CPU seconds those stages "
                                        "took, by stage", ["stage"], registry=r)
        self.forecast_error = Histogram("uhmr_forecast_error_ratio", "a request's measured "
                                        "over forecast CPU seconds, by stage", ["stage"],
                                        buckets=_RATIO_BUCKETS, registry=r)
        self.refused_at_door = Histogram("uhmr_door_refusal_seconds", "from a request's "
                                         "first byte to its refusal (429, 504) sent at the "
                                         "door, its body unread", buckets=_LATENCY_BUCKETS,
                                         registry=r)
        self.calibration = Gauge("uhmr_forecast_calibration", "the calibration's slope: the "
                                 "wall seconds a planned request took per ideal second of its "
                                 "forecast, fitted as a line", registry=r)
        self.delay = Gauge("uhmr_forecast_delay_seconds", "the calibration's fixed delay: the "
                           "wall seconds a planned request took beyond its slope", registry=r)
        self.backlog = Gauge("uhmr_forecast_backlog_seconds", "the forecast seconds of the "
                             "planned work admitted and not yet done", registry=r)
        self.admissions = Counter("uhmr_admissions", "requests admitted or refused by the "
                                  "forecast and the limits, by path (boxes|detection, +refine, "
                                  "+mesh; unread: refused at the door)", ["path", "outcome"],
                                  registry=r)
        self.late_results = Counter("uhmr_late_results", "requests whose batch finished after "
                                    "their deadline (computed, answered 504)", registry=r)

    def describe_service(self, version: str, model_info: Mapping[str, object],
                         precision: str) -> None:
        """Fill ``uhmr_service_info``; `model_info` is the Predictor's description ({} while
        the model loads: its labels are then empty)."""
        checkpoint = model_info.get("checkpoint")
        named = checkpoint if isinstance(checkpoint, Mapping) else {}
        self.service_info.info({
            "version": version,
            "weights": str(model_info.get("weights") or ""),
            "checkpoint": str(named.get("file", "")),
            "checkpoint_sha256": str(named.get("sha256", "")),
            "trained_on": str(model_info.get("trained_on") or ""),
            "precision": precision,
        })
