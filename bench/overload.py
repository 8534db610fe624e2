"""Bursts against the service: what is answered, how fast, and what the server spent.

For each settings profile (`default`, and `tight`: the issue's UHMR_MAX_QUEUED_VIEWS=16,
UHMR_MAX_BATCH_VIEWS=8, UHMR_REQUEST_TIMEOUT_S=5) and each image kind (640x480 JPEG renders,
and the same upscaled to 12 megapixels), the script first measures the closed-loop capacity
(`--capacity-clients` clients, each sending its next request when the last is answered, for
`--capacity-s` seconds) and then, on a fresh server each, fires bursts of 50, 200 and 500
requests at once (1-8 views each, seeded; person boxes given). Reported per burst: answers by
status, latency percentiles by outcome, time to the first 429, the 200s against what the
closed-loop capacity serves in the burst's wall time, how late each 504 came after its deadline,
work dropped or computed after its deadline (from /metrics), and the server's peak resident
memory (VmHWM).

    nice .venv/bin/python bench/overload.py --out bench/results/overload.md
"""

import argparse
import asyncio
import io
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.memory import rss_mib  # noqa: E402
from bench.serve_load import View, free_port, machine, render_pool, start_server  # noqa: E402

PROFILES = {
    "default": {},
    "tight": {"UHMR_MAX_QUEUED_VIEWS": "16", "UHMR_MAX_BATCH_VIEWS": "8",
              "UHMR_REQUEST_TIMEOUT_S": "5"},
}
DEFAULT_TIMEOUT_S = 60.0


def upscale(pool: list[list[View]], size: tuple[int, int]) -> list[list[View]]:
    """The same views as `size` JPEGs (quality 90), boxes scaled."""
    out = []
    for person in pool:
        views = []
        for v in person:
            image = Image.open(io.BytesIO(v.jpeg)).convert("RGB")
            sx, sy = size[0] / image.width, size[1] / image.height
            buf = io.BytesIO()
            image.resize(size, Image.BICUBIC).save(buf, format="JPEG", quality=90)
            x1, y1, x2, y2 = v.box
            views.append(View(buf.getvalue(), [x1 * sx, y1 * sy, x2 * sx, y2 * sy]))
        out.append(views)
    return out


def make_requests(pool: list[list[View]], n: int, seed: int) -> list[dict[str, object]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        person = pool[int(rng.integers(len(pool)))]
        views = [person[int(j)] for j in rng.permutation(len(person))[: int(rng.integers(1, 9))]]
        out.append({
            "files": [("images", (f"v{i}.jpg", v.jpeg, "image/jpeg"))
                      for i, v in enumerate(views)],
            "data": {"boxes": str([v.box for v in views])},
            "params": {"mesh": "none"},
        })
    return out


def metric(text: str, pattern: str) -> float:
    """Sum of the samples whose name and labels match `pattern` (a regex)."""
    return sum(float(m.group(1)) for m in re.finditer(rf"^{pattern} (\S+)$", text, re.M))


@dataclass
class Outcome:
    status: int  # 0: a transport error
    latency_s: float
    answered_at_s: float  # since the burst started


@dataclass
class BurstResult:
    profile: str
    kind: str
    size: int
    capacity_rps: float
    wall_s: float
    outcomes: list[Outcome] = field(default_factory=list)
    first_429_s: float | None = None
    expired: float = 0.0
    late: float = 0.0
    peak_mib: float = 0.0
    timeout_s: float = DEFAULT_TIMEOUT_S

    def count(self, status: int) -> int:
        return sum(o.status == status for o in self.outcomes)

    def percentiles(self, status: int) -> str:
        lat = [o.latency_s for o in self.outcomes if o.status == status]
        if not lat:
            return "-"
        p = np.percentile(lat, [50, 90, 99]) * 1000
        return f"{p[0]:.0f} / {p[1]:.0f} / {p[2]:.0f}"

    def worst_504_late_s(self) -> str:
        late = [o.latency_s - self.timeout_s for o in self.outcomes if o.status == 504]
        return f"{max(late):+.2f}" if late else "-"

    def row(self) -> str:
        expected = self.capacity_rps * self.wall_s
        ratio = self.count(200) / expected if expected > 0 else float("nan")
        errors = sum(o.status not in (200, 429, 504) for o in self.outcomes)
        first = "-" if self.first_429_s is None else f"{self.first_429_s * 1000:.0f}"
        return (f"| {self.profile} | {self.kind} | {self.size} | {self.count(200)} | "
                f"{self.count(429)} | {self.count(504)} | {errors} | {self.wall_s:.1f} | "
                f"{self.capacity_rps:.2f} | {ratio:.2f} | {first} | {self.percentiles(200)} | "
                f"{self.percentiles(429)} | {self.percentiles(504)} | "
                f"{self.worst_504_late_s()} | {self.expired:.0f} | {self.late:.0f} | "
                f"{self.peak_mib:.0f} |")


async def closed_loop(url: str, requests: list[dict[str, object]], clients: int,
                      seconds: float) -> float:
    """Requests answered 200 per second by `clients` closed-loop clients."""
    done = 0
    stop = time.monotonic() + seconds

    async def client(k: int) -> None:
        nonlocal done
        i = k
        async with httpx.AsyncClient(base_url=url, timeout=120) as c:
            while time.monotonic() < stop:
                request = requests[i % len(requests)]
                r = await c.post("/reconstruct", **request)  # type: ignore[arg-type]
                if r.status_code == 200:
                    done += 1
                elif r.status_code == 429:
                    await asyncio.sleep(float(r.headers.get("retry-after", "1")))
                i += clients

    start = time.monotonic()
    await asyncio.gather(*(client(k) for k in range(clients)))
    return done / (time.monotonic() - start)


async def burst(url: str, requests: list[dict[str, object]]) -> tuple[list[Outcome], float]:
    limits = httpx.Limits(max_connections=len(requests), max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=url, timeout=180, limits=limits) as c:
        start = time.monotonic()

        async def one(request: dict[str, object]) -> Outcome:
            t = time.monotonic()
            try:
                r = await c.post("/reconstruct", **request)  # type: ignore[arg-type]
                status = r.status_code
            except httpx.HTTPError:
                status = 0
            now = time.monotonic()
            return Outcome(status, now - t, now - start)

        outcomes = await asyncio.gather(*(one(r) for r in requests))
    return list(outcomes), max(o.answered_at_s for o in outcomes)


def run_profile(profile: str, kind: str, pool: list[list[View]], sizes: list[int],
                args: argparse.Namespace) -> list[BurstResult]:
    env = {"UHMR_TORCH_THREADS": args.torch_threads, **PROFILES[profile]}
    timeout = float(env.get("UHMR_REQUEST_TIMEOUT_S", DEFAULT_TIMEOUT_S))
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server("on", port, env)
    try:
        capacity = asyncio.run(closed_loop(url, make_requests(pool, 64, args.seed),
                                           args.capacity_clients, args.capacity_s))
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    results = []
    for size in sizes:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_server("on", port, env)
        try:
            outcomes, wall = asyncio.run(burst(url, make_requests(pool, size, args.seed + size)))
            time.sleep(0.5)
            text = httpx.get(url + "/metrics", timeout=10).text
            refused = [o.answered_at_s for o in outcomes if o.status == 429]
            result = BurstResult(
                profile, kind, size, capacity, wall, outcomes,
                min(refused) if refused else None,
                expired=metric(text, r"uhmr_expired_total\{[^}]*\}"),
                late=metric(text, "uhmr_late_results_total"),
                peak_mib=rss_mib(proc.pid, "VmHWM"), timeout_s=timeout)
            print(result.row(), flush=True)
            results.append(result)
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", default="default,tight")
    parser.add_argument("--kinds", default="small,12mp")
    parser.add_argument("--bursts", default="50,200,500")
    parser.add_argument("--capacity-clients", type=int, default=8)
    parser.add_argument("--capacity-s", type=float, default=20.0)
    parser.add_argument("--samples", type=int, default=4, help="synthetic people in the pool")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", default="2")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    small, source = render_pool(args.samples, args.seed, (640, 480))
    pools = {"small": small}
    if "12mp" in args.kinds:
        pools["12mp"] = upscale(small, (4000, 3000))
    sizes = [int(s) for s in args.bursts.split(",")]
    head = ("| profile | images | burst | 200 | 429 | 504 | errors | wall s | capacity req/s "
            "| 200s / (capacity x wall) | first 429 ms | p50/p90/p99 ms 200 | ... 429 | ... 504 "
            "| worst 504 after deadline s | expired (dropped) | computed after deadline "
            "| peak RSS MiB |")
    print(head, flush=True)
    results = []
    for profile in args.profiles.split(","):
        for kind in args.kinds.split(","):
            results += run_profile(profile, kind, pools[kind], sizes, args)
    mean_mb = np.mean([len(v.jpeg) for p in pools.get("12mp", small) for v in p]) / 1e6
    lines = [
        "# Bursts (`bench/overload.py`)",
        "",
        f"Machine: {machine()}. Views: {source}; `12mp`: the same upscaled to 4000x3000 "
        f"(JPEG q90, about {mean_mb:.1f} MB a view). "
        "Demo checkpoint, boxes given, mesh=none, 1-8 views a request. Capacity: "
        f"{args.capacity_clients} closed-loop clients for {args.capacity_s:g} s on its own "
        "server; "
        "each burst on a fresh server. Profiles: `default` (the shipped settings); `tight` "
        "(UHMR_MAX_QUEUED_VIEWS=16, UHMR_MAX_BATCH_VIEWS=8, UHMR_REQUEST_TIMEOUT_S=5).",
        "",
        f"Command: `nice .venv/bin/python bench/overload.py --bursts {args.bursts} "
        f"--capacity-s {args.capacity_s:g}`",
        "",
        head,
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|---:|---:|---:|---:|",
        *(r.row() for r in results),
    ]
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
