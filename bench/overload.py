"""Bursts against the service on each request path: what is served, how fast, and what is refused.

For each path (`boxes`: person boxes given, ``?refine=none``; `default`: no boxes, so BlazePose
finds the person and its keypoints refine the fit, the shipped default; `mixed`: the two
alternating) the script measures the closed-loop capacity on a server of its own
(`--capacity-clients` clients, each sending its next request when the last is answered, for
`--capacity-s` seconds), then fires bursts of 50, 200 and 500 requests at once at the same
server (its forecast has learned the path under load), and a `cold` burst of 200 at a fresh
server, whose forecast knows only its warm-up. Every request carries 4 views (640x480 renders
of one person); the bodies are encoded once and sent by a plain asyncio client that reads the
answer while it sends (`post`), so the client's own CPU goes to sending them.
Settings: the issue's profile (UHMR_MAX_QUEUED_VIEWS=16, UHMR_MAX_BATCH_VIEWS=8,
UHMR_REQUEST_TIMEOUT_S=5), BlazePose.

Targets per burst (issue 28): 200s >= 0.8 x min(burst, capacity x deadline); 504s <= 2% of the
burst, each within deadline + 1 s; 429s answered within 100 ms at p99; peak RSS stated.

    nice .venv/bin/python bench/overload.py --out bench/results/overload.md
"""

import argparse
import asyncio
import re
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlencode

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.memory import rss_mib  # noqa: E402
from bench.serve_load import View, free_port, machine, render_pool, start_server  # noqa: E402

SETTINGS = {"UHMR_MAX_QUEUED_VIEWS": "16", "UHMR_MAX_BATCH_VIEWS": "8",
            "UHMR_REQUEST_TIMEOUT_S": "5", "UHMR_DETECTOR": "blazepose"}
VIEWS = 4
PATHS = ("boxes", "default", "mixed")
STAGES = ("decoding", "detection", "forward", "refinement", "respond")


@dataclass(frozen=True)
class Body:
    """One request, encoded once: the multipart bytes, their content type and the query."""

    content: bytes
    content_type: str
    params: dict[str, str]


def encode(views: list[View], boxes: bool) -> Body:
    boundary = uuid.uuid4().hex
    parts = []
    for i, v in enumerate(views):
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="images"; '
                     f'filename="v{i}.jpg"\r\nContent-Type: image/jpeg\r\n\r\n'.encode()
                     + v.jpeg + b"\r\n")
    if boxes:
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="boxes"\r\n\r\n'
                     f'{[v.box for v in views]}\r\n'.encode())
    parts.append(f"--{boundary}--\r\n".encode())
    params = {"mesh": "none"} | ({"refine": "none"} if boxes else {})
    return Body(b"".join(parts), f"multipart/form-data; boundary={boundary}", params)


def bodies(pool: list[list[View]], path: str) -> list[Body]:
    """A request body per person (4 of its views); `mixed` alternates the two paths."""
    out = []
    for k, person in enumerate(pool):
        boxes = path == "boxes" or (path == "mixed" and k % 2 == 0)
        out.append(encode(person[:VIEWS], boxes))
    return out


async def post(port: int, body: Body, expect: bool = False) -> tuple[int, dict[str, str], float]:
    """POST one request on a connection of its own; (status, headers, the seconds its
    connection took to open), status 0 on a transport error.

    A plain asyncio client: it writes the request and reads the answer at the same time, so a
    refusal sent before the body was read (the door's 429) arrives at once, as it does for a
    client that reads while it sends (as curl does); httpx reads only after sending all.
    `expect`: it sends ``Expect: 100-continue`` and the body only after the server's ``100
    Continue`` (uvicorn sends it when the app first reads the body), so a refused body is
    never sent.
    """
    start = time.monotonic()
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
    except OSError:
        return 0, {}, time.monotonic() - start
    connect_s = time.monotonic() - start
    head = (f"POST /reconstruct?{urlencode(body.params)} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Content-Type: {body.content_type}\r\nContent-Length: {len(body.content)}\r\n"
            + "Expect: 100-continue\r\n" * expect + "Connection: close\r\n\r\n").encode()
    writer.write(head if expect else head + body.content)
    sending = asyncio.create_task(writer.drain())
    try:
        status, headers = await _answer_head(reader)
        if status == 100:
            writer.write(body.content)
            status, headers = await _answer_head(reader)
        await reader.readexactly(int(headers.get("content-length", "0")))
    except (OSError, IndexError, ValueError, asyncio.IncompleteReadError):
        return 0, {}, connect_s
    finally:
        sending.cancel()
        writer.close()
    return status, headers, connect_s


async def _answer_head(reader: asyncio.StreamReader) -> tuple[int, dict[str, str]]:
    """An answer's status line and headers."""
    status = int((await reader.readline()).split()[1])
    headers = {}
    while (line := await reader.readline()) not in (b"\r\n", b""):
        name, _, value = line.decode("latin-1").partition(":")
        headers[name.strip().lower()] = value.strip()
    return status, headers


@dataclass
class Outcome:
    index: int  # order sent
    status: int  # 0: a transport error
    latency_s: float
    connect_s: float = 0.0  # of which opening the connection (the client's and the kernel's)


@dataclass
class Row:
    path: str
    size: int
    capacity_rps: float
    timeout_s: float
    outcomes: list[Outcome] = field(default_factory=list)
    wall_s: float = 0.0
    peak_mib: float = 0.0
    forecast_error: dict[str, float] = field(default_factory=dict)
    door: str = "-"  # 429s refused at the door (body unread) and the server's p99 for them

    def count(self, status: int) -> int:
        return sum(o.status == status for o in self.outcomes)

    def p(self, status: int, q: float, sent: bool = False) -> float | None:
        """The `q`-th percentile latency of the `status` answers (`sent`: from the request's
        first byte sent, its connection open)."""
        lat = [o.latency_s - sent * o.connect_s for o in self.outcomes if o.status == status]
        return float(np.percentile(lat, q)) if lat else None

    def target(self) -> float:
        return 0.8 * min(self.size, self.capacity_rps * self.timeout_s)

    def order(self) -> str:
        """How far the 200s keep arrival order: their mean send index over the mean of the
        first n indices (1.0: exactly the first n were served)."""
        served = [o.index for o in self.outcomes if o.status == 200]
        if not served:
            return "-"
        return f"{np.mean(served) / ((len(served) - 1) / 2 or 1):.2f}"

    def cells(self) -> list[str]:
        n504 = self.count(504)
        late = [o.latency_s - self.timeout_s for o in self.outcomes if o.status == 504]
        p99_429 = self.p(429, 99)
        p99_sent = self.p(429, 99, sent=True)
        errors = sum(o.status not in (200, 429, 504) for o in self.outcomes)
        ok = (self.count(200) >= self.target() and n504 <= 0.02 * self.size
              and all(x <= 1.0 for x in late) and (p99_429 is None or p99_429 <= 0.1)
              and errors == 0)
        p50 = self.p(200, 50)
        return [self.path, str(self.size), f"{self.capacity_rps:.2f}", f"{self.target():.0f}",
                str(self.count(200)), str(self.count(429)), str(n504), str(errors),
                f"{100 * n504 / self.size:.1f}", f"{max(late):+.2f}" if late else "-",
                "-" if p99_429 is None else f"{p99_429 * 1000:.0f}",
                "-" if p99_sent is None else f"{p99_sent * 1000:.0f}", self.door,
                "-" if p50 is None else f"{p50 * 1000:.0f}", self.order(),
                f"{self.wall_s:.1f}", f"{self.peak_mib:.0f}",
                " ".join(f"{s[:3]} {v:.2f}" for s, v in self.forecast_error.items()) or "-",
                "yes" if ok else "**no**"]


HEAD = ["path", "burst", "capacity req/s", "target 200s", "200", "429", "504", "errors",
        "504 %", "worst 504 after deadline s", "429 p99 ms", "429 p99 from the first byte ms",
        "429s at the door: count, server p99 ms", "200 p50 ms",
        "arrival order of 200s", "wall s", "peak RSS MiB",
        "forecast error (measured / forecast CPU s)", "targets met"]


async def closed_loop(port: int, requests: list[Body], clients: int, seconds: float,
                      expect: bool = False) -> float:
    """Requests answered 200 per second by `clients` closed-loop clients."""
    done = 0
    stop = time.monotonic() + seconds

    async def client(k: int) -> None:
        nonlocal done
        i = k
        while time.monotonic() < stop:
            status, headers, _ = await post(port, requests[i % len(requests)], expect)
            if status == 200:
                done += 1
            elif status == 429:
                await asyncio.sleep(float(headers.get("retry-after", "1")))
            i += clients

    start = time.monotonic()
    await asyncio.gather(*(client(k) for k in range(clients)))
    return done / (time.monotonic() - start)


async def burst(port: int, requests: list[Body], size: int, expect: bool = False
                ) -> tuple[list[Outcome], float]:
    start = time.monotonic()

    async def one(i: int) -> Outcome:
        t = time.monotonic()
        status, _, connect_s = await post(port, requests[i % len(requests)], expect)
        return Outcome(i, status, time.monotonic() - t, connect_s)

    outcomes = await asyncio.gather(*(one(i) for i in range(size)))
    return list(outcomes), time.monotonic() - start


def metric(text: str, pattern: str) -> float:
    """Sum of the samples whose name and labels match `pattern` (a regex)."""
    return sum(float(m.group(1)) for m in re.finditer(rf"^{pattern} (\S+)$", text, re.M))


def forecast_error(after: str, before: str) -> dict[str, float]:
    """Per stage, the CPU seconds measured over those forecast, in the burst (between two
    scrapes of /metrics); ``all``: over the stages together."""
    out = {}
    sums = [0.0, 0.0]
    for stage in STAGES:
        def delta(name: str, stage: str = stage) -> float:
            pattern = rf'{name}\{{stage="{stage}"\}}'
            return metric(after, pattern) - metric(before, pattern)

        planned = delta("uhmr_forecast_seconds_total")
        if planned > 0:
            out[stage] = delta("uhmr_measured_seconds_total") / planned
            sums[0] += delta("uhmr_measured_seconds_total")
            sums[1] += planned
    if sums[1] > 0:
        out["all"] = sums[0] / sums[1]
    return out


def door_refusals(after: str, before: str) -> str:
    """How many refusals the door sent in the burst (bodies unread) and the bucket bound of
    its server-side p99."""
    count = (metric(after, "uhmr_door_refusal_seconds_count")
             - metric(before, "uhmr_door_refusal_seconds_count"))
    if count == 0:
        return "0"
    pattern = r'^uhmr_door_refusal_seconds_bucket\{le="([^"]+)"\} (\S+)$'
    old = {m.group(1): float(m.group(2)) for m in re.finditer(pattern, before, re.M)}
    for m in re.finditer(pattern, after, re.M):
        if float(m.group(2)) - old.get(m.group(1), 0.0) >= 0.99 * count:
            return f"{count:.0f}, <= {float(m.group(1)) * 1000:.0f}"
    return f"{count:.0f}"


def run_path(path: str, pool: list[list[View]], sizes: list[int], args: argparse.Namespace,
             code: Path) -> list[Row]:
    """A server of its own: the closed-loop capacity, then each burst (the server idle for
    `--gap-s` before each); and a burst of the middle size on a fresh server (`cold`: the
    forecast knows only its warm-up)."""
    env = {"UHMR_TORCH_THREADS": args.torch_threads, **SETTINGS}
    timeout = float(SETTINGS["UHMR_REQUEST_TIMEOUT_S"])
    requests = bodies(pool, path)
    rows: list[Row] = []

    def fire(port: int, size: int, label: str, capacity: float, pid: int) -> None:
        url = f"http://127.0.0.1:{port}"
        before = httpx.get(url + "/metrics", timeout=10).text
        outcomes, wall = asyncio.run(burst(port, requests, size, args.expect_continue))
        time.sleep(0.5)
        after = httpx.get(url + "/metrics", timeout=10).text
        row = Row(label, size, capacity, timeout, outcomes, wall, rss_mib(pid, "VmHWM"),
                  forecast_error(after, before), door_refusals(after, before))
        print("| " + " | ".join(row.cells()) + " |", flush=True)
        rows.append(row)

    port = free_port()
    proc = start_server("on", port, env, code)
    try:
        capacity = asyncio.run(closed_loop(port, requests, args.capacity_clients,
                                           args.capacity_s, args.expect_continue))
        for size in sizes:
            time.sleep(args.gap_s)
            fire(port, size, path, capacity, proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    if args.cold:
        port = free_port()
        proc = start_server("on", port, env, code)
        try:
            fire(port, sizes[len(sizes) // 2], f"{path}, cold", capacity, proc.pid)
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", default=",".join(PATHS))
    parser.add_argument("--bursts", default="50,200,500")
    parser.add_argument("--capacity-clients", type=int, default=8)
    parser.add_argument("--capacity-s", type=float, default=15.0)
    parser.add_argument("--gap-s", type=float, default=3.0, help="idle before each burst")
    parser.add_argument("--no-cold", dest="cold", action="store_false",
                        help="leave out the burst on a fresh server")
    parser.add_argument("--samples", type=int, default=4, help="synthetic people in the pool")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", default="2")
    parser.add_argument("--code", type=Path, default=ROOT,
                        help="the checkout the servers run (e.g. a worktree of main: before)")
    parser.add_argument("--expect-continue", action="store_true",
                        help="clients send Expect: 100-continue (a refused body is never sent)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    pool, source = render_pool(args.samples, args.seed, (640, 480))
    sizes = [int(s) for s in args.bursts.split(",")]
    print("| " + " | ".join(HEAD) + " |", flush=True)
    rows = [row for path in args.paths.split(",")
            for row in run_path(path, pool, sizes, args, args.code)]
    lines = [
        "| " + " | ".join(HEAD) + " |",
        "|---|" + "---:|" * (len(HEAD) - 3) + "---|---|",
        *("| " + " | ".join(r.cells()) + " |" for r in rows),
    ]
    text = (f"Machine: {machine()}. Views: {source}, {VIEWS} a request. Settings: "
            + ", ".join(f"{k}={v}" for k, v in SETTINGS.items())
            + f", UHMR_TORCH_THREADS={args.torch_threads}. Capacity: {args.capacity_clients} "
            f"closed-loop clients for {args.capacity_s:g} s."
            + " Clients send Expect: 100-continue." * args.expect_continue + "\n\n"
            + "\n".join(lines) + "\n")
    if args.out is not None:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
