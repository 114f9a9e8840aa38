"""``GET /metrics``: the service's metrics in the Prometheus text exposition format
(https://prometheus.io/docs/instrumenting/exposition_formats/), with ``prometheus_client``.

Each app has its own :class:`~prometheus_client.CollectorRegistry` (several apps may run in one
process, as in the tests). Requests are counted by route *template* (``/v1/scenes/{scene_id}``,
never the raw path, so that the number of series stays bounded), method and status; their
latency goes into a histogram. The rest is read from the running service at scrape time:

- ``topofield_scenes_loaded``, ``topofield_scene_memory_bytes{scene}`` (bounded by
  ``max_loaded_scenes``), ``topofield_scene_loads_total``;
- ``topofield_jobs{state}`` (queued, running, succeeded, failed, cancelled);
- ``topofield_zenoh_queries_total{kind}`` (regions, objects, localize, plan, topomap, pose);
- ``process_*`` (resident memory, CPU seconds, open files: prometheus_client's process
  collector, on Linux).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, get_args

from prometheus_client import CollectorRegistry, Counter, Histogram, ProcessCollector
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.registry import Collector

from topofield_client.models import JobState

if TYPE_CHECKING:  # deps imports the app's pieces; only the type is needed here
    from topofield_service.deps import ServiceState

__all__ = ["CONTENT_TYPE_LATEST", "ServiceMetrics"]

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30)
"""Seconds: queries take milliseconds, scene loads and big uploads seconds."""

UNMATCHED = "<unmatched>"
"""The route label of requests no route matched (404s of unknown paths)."""


class _StateCollector(Collector):
    """The service's state, read when scraped (nothing to keep in sync)."""

    def __init__(self, get_state: Callable[[], ServiceState | None]) -> None:
        self.get_state = get_state

    def collect(self) -> Iterable[Metric]:
        state = self.get_state()
        loaded = GaugeMetricFamily("topofield_scenes_loaded", "Scenes loaded in memory")
        memory = GaugeMetricFamily(
            "topofield_scene_memory_bytes",
            "Memory of each loaded scene (field + index), bytes",
            labels=["scene"],
        )
        loads = CounterMetricFamily("topofield_scene_loads", "Scene loads since start")
        jobs = GaugeMetricFamily("topofield_jobs", "Job records by state", labels=["state"])
        zenoh = CounterMetricFamily(
            "topofield_zenoh_queries", "zenoh queries and poses received, by kind", labels=["kind"]
        )
        if state is not None:
            scenes = state.registry.loaded()
            loaded.add_metric([], len(scenes))
            for sid, nbytes in scenes.items():
                memory.add_metric([sid], nbytes)
            loads.add_metric([], state.registry.loads)
            counts = dict.fromkeys(get_args(JobState), 0)
            for job in state.jobs.list():
                counts[job.state] = counts.get(job.state, 0) + 1
            for name, n in counts.items():
                jobs.add_metric([name], n)
            bridge = state.bridge
            if bridge is not None:
                for kind, n in sorted(dict(bridge.queries).items()):
                    zenoh.add_metric([kind], n)
        ros2 = CounterMetricFamily(
            "topofield_ros2_poses", "ROS 2 poses answered and inputs refused", labels=["outcome"]
        )
        if state is not None and state.ros2 is not None:
            ros2.add_metric(["answered"], state.ros2.answered)
            ros2.add_metric(["refused"], sum(state.ros2.refusals.values()))
        yield from (loaded, memory, loads, jobs, zenoh, ros2)


class ServiceMetrics:
    """The metrics of one app."""

    def __init__(self, get_state: Callable[[], ServiceState | None]) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "topofield_http_requests",
            "HTTP requests answered, by method, route template and status",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "topofield_http_request_duration_seconds",
            "Time from request to the end of the response, by method and route template",
            ["method", "route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        ProcessCollector(registry=self.registry)
        self.registry.register(_StateCollector(get_state))

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        """Count one answered request."""
        self.requests.labels(method, route, str(status)).inc()
        self.latency.labels(method, route).observe(seconds)

    def render(self) -> bytes:
        """The exposition text (``CONTENT_TYPE_LATEST``)."""
        return generate_latest(self.registry)
