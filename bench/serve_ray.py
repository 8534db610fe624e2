"""What Ray Serve costs: the same closed-loop load on plain uvicorn and through Serve (1 and 2
replicas), in one run.

The load generator, the images and the uvicorn server are bench/serve_load.py's (imported,
not copied): closed-loop httpx clients, each request 1..8 seeded views of one synthetic person
(full-image JPEGs, boxes given, ``mesh=none``), 429 answered by sleeping Retry-After. Targets:

    uvicorn   one uvicorn process (`serve_load.start_server`, batching on: the defaults)
    serve-1   service.ray_serve on a local Ray instance (one node), one replica
    serve-2   the same deployment rescaled to two replicas

Every target has the same settings (UHMR_DETECTOR=none, batching defaults, one torch thread
per process) and all stay up for the whole run; levels are the outer loop, targets the inner,
so drifts in the machine's load hit all alike (Serve is rescaled in place between its two).
On a 2-core machine the point is Serve's overhead (its proxy, a second hop per request), not
a speed-up: 2 replicas share the two cores with the proxy and the clients. Serve's added
latency per request is the p50 at 1 client through serve-1 minus uvicorn's.

    nice .venv/bin/python bench/serve_ray.py --out bench/results/ray.md
"""

import argparse
import asyncio
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serve_load import (  # noqa: E402
    LevelResult,
    free_port,
    machine,
    render_pool,
    run_level,
    start_server,
)

TARGETS = ("uvicorn", "serve-1", "serve-2")


def start_serve(port: int, temp_dir: str) -> str:
    """A local Ray instance with Serve's HTTP proxy on `port`; its URL."""
    import ray
    from ray import serve

    # Ray's default root (also where a new instance's address is written): ours, not the
    # machine's shared /tmp/ray.
    os.environ["RAY_TMPDIR"] = temp_dir
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             _temp_dir=os.path.join(temp_dir, "ray"))
    serve.start(proxy_location="HeadOnly", http_options={"host": "127.0.0.1", "port": port})
    return f"http://127.0.0.1:{port}"


def deploy(replicas: int, env: dict[str, str]) -> None:
    """Deploy (or rescale) the service with `replicas` replicas; return once they all serve.

    One app at route prefix /, as in deploy/ray/serve_config.yaml: serve-1 and serve-2 are the
    same deployment, rescaled in place.
    """
    from ray import serve

    from service.ray_serve import UHMRDeployment

    deployment = UHMRDeployment.options(
        num_replicas=replicas,
        ray_actor_options={"num_cpus": 1, "runtime_env": {"env_vars": env}})
    serve.run(deployment.bind(), name="uhmr", route_prefix="/")
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        status = serve.status().applications["uhmr"].deployments["uhmr"]
        if status.status == "HEALTHY" and status.replica_states == {"RUNNING": replicas}:
            return
        time.sleep(0.5)
    raise RuntimeError(f"Serve did not reach {replicas} replicas: {status}")


def proxy_pid() -> int:
    """Serve's HTTP proxy, a child of this process's Ray instance."""
    import psutil

    return next(p.pid for p in psutil.Process().children(recursive=True)
                if p.cmdline()[:1] == ["ray::ProxyActor"])


def stop_serve(temp_dir: str) -> None:
    import ray
    from ray import serve

    if ray.is_initialized():
        try:
            serve.shutdown()
        finally:
            ray.shutdown()  # stops the local instance this process started
    shutil.rmtree(temp_dir, ignore_errors=True)


def row(r: LevelResult) -> str:
    lat = np.asarray(r.latencies) * 1000 if r.latencies else np.full(1, np.nan)
    p50, p95, p99 = np.percentile(lat, [50, 95, 99])
    attempts = r.ok + r.rejected + r.errors
    # Through Serve, /metrics reaches one replica: the batch sizes hold for one replica only.
    batch = f"{r.batch_views:.1f}" if r.mode != "serve-2" else "-"
    return (f"| {r.mode} | {r.clients} | {r.ok / r.seconds:.2f} | {r.views / r.seconds:.1f} | "
            f"{p50:.0f} | {p95:.0f} | {p99:.0f} | {100 * r.rejected / max(attempts, 1):.1f} | "
            f"{r.errors} | {batch} | {r.cpu_ms_per_view:.1f} |")


def p50_ms(r: LevelResult | None) -> float:
    return float(np.percentile(r.latencies, 50)) * 1000 if r and r.latencies else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", default="1,4,16")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds per level, unmeasured")
    parser.add_argument("--duration", type=float, default=15.0, help="measured seconds per level")
    parser.add_argument("--samples", type=int, default=4, help="synthetic people in the pool")
    parser.add_argument("--image-size", default="640x480")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown here")
    args = parser.parse_args()
    command = "nice .venv/bin/python bench/serve_ray.py " + shlex.join(sys.argv[1:])
    w, h = (int(v) for v in args.image_size.split("x"))
    pool, source = render_pool(args.samples, args.seed, (w, h))
    env = {"UHMR_DETECTOR": "none", "UHMR_MAX_BATCH_VIEWS": "32",
           "UHMR_MAX_BATCH_DELAY_MS": "10", "UHMR_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    if "UHMR_CHECKPOINT" not in os.environ and not (ROOT / "model/assets/uhmr_demo.safetensors"
                                                   ).is_file():
        env["UHMR_NETWORK_CONFIG"] = "demo"  # same network size as the demo checkpoint
    load_before = os.getloadavg()
    temp_dir = tempfile.mkdtemp(prefix="uhmr-ray-bench-")  # short: Ray's unix sockets live here
    server = None
    results: list[LevelResult] = []
    try:
        t0 = time.monotonic()
        server = start_server("on", (port := free_port()), env)
        plain_url = f"http://127.0.0.1:{port}"
        serve_url = start_serve(free_port(), temp_dir)
        deploy(1, env)
        startup_s = time.monotonic() - t0
        proxy = proxy_pid()
        info: dict[str, Any] = httpx.get(plain_url + "/info", timeout=10).json()
        replicas, rescale_s = 1, []
        for level, clients in enumerate(int(c) for c in args.clients.split(",")):
            # uvicorn, then Serve at its current size, then rescaled: one rescale per level.
            sizes = (1, 2) if level % 2 == 0 else (2, 1)
            for target in ("uvicorn", *(f"serve-{n}" for n in sizes)):
                if target != "uvicorn" and int(target[-1]) != replicas:
                    replicas = int(target[-1])
                    t1 = time.monotonic()
                    deploy(replicas, env)
                    rescale_s.append(time.monotonic() - t1)
                url, pid = (plain_url, server.pid) if target == "uvicorn" else (serve_url, proxy)
                res = asyncio.run(run_level(url, pid, target, clients, pool, args.seed,
                                            args.warmup, args.duration))
                print(row(res), flush=True)
                results.append(res)
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=60)
        stop_serve(temp_dir)
    load_after = os.getloadavg()
    by = {(r.mode, r.clients): r for r in results}
    header = ("| target | clients | requests/s | views/s | p50 ms | p95 ms | p99 ms | 429 % | "
              "errors | views/batch | CPU ms/view |\n|---|---|---|---|---|---|---|---|---|---|---|")
    order = {t: i for i, t in enumerate(TARGETS)}
    lines = [
        f"Machine: {machine()}; Ray {__import__('ray').__version__}.",
        f"Command: `{command}`.",
        f"Model: {info['model']['weights']} weights, {info['model']['parameters']:,} parameters, "
        f"input {info['model']['input_size']} px; one torch thread per server process or "
        "replica; batching on (UHMR_MAX_BATCH_VIEWS=32, UHMR_MAX_BATCH_DELAY_MS=10).",
        f"Images: {source}; 1..8 views per request (seeded), boxes given, mesh=none.",
        f"Each level: {args.warmup:.0f} s warm-up, then {args.duration:.0f} s measured; "
        "clients, uvicorn, Ray and Serve share the machine. Start-up (uvicorn, Ray, Serve "
        f"with one replica) {startup_s:.0f} s; rescaling between 1 and 2 replicas "
        + ", ".join(f"{t:.0f}" for t in rescale_s) + " s.",
        f"Load average (1/5/15 min) before: {load_before[0]:.1f}/{load_before[1]:.1f}/"
        f"{load_before[2]:.1f}, after: " + "/".join(f"{v:.1f}" for v in load_after) +
        " (above ~2 means other jobs shared the 2 cores).",
        "CPU ms/view: uvicorn, the whole server process; serve-1 and serve-2, Serve's HTTP "
        "proxy alone (the replicas' own cost is the server's). views/batch: from the /metrics "
        "of one replica, so not given for serve-2.",
        "", header,
        *[row(r) for r in sorted(results, key=lambda r: (order[r.mode], r.clients))],
        "",
    ]
    for c in (int(c) for c in args.clients.split(",")):
        plain, one, two = (by.get((t, c)) for t in TARGETS)
        if plain and one and two and plain.views:
            lines.append(
                f"{c} client(s): p50 {p50_ms(plain):.0f} ms uvicorn, {p50_ms(one):.0f} ms "
                f"serve-1 (+{p50_ms(one) - p50_ms(plain):.0f} ms), {p50_ms(two):.0f} ms serve-2; "
                f"views/s {one.views / one.seconds / (plain.views / plain.seconds):.2f}x "
                f"(serve-1) and {two.views / two.seconds / (plain.views / plain.seconds):.2f}x "
                "(serve-2) of uvicorn's.")
    first = min(int(c) for c in args.clients.split(","))
    added = p50_ms(by.get(("serve-1", first))) - p50_ms(by.get(("uvicorn", first)))
    lines.append(f"\nServe's added latency per request (p50 through serve-1 minus uvicorn's, "
                 f"{first} client): {added:.0f} ms.")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
