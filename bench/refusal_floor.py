"""The floor under a burst's 429 latency: `bench/overload.py`'s client against servers that do
nothing but refuse.

Two servers, each in its own process on this machine, answer every request with 429 as soon as
its headers are in, the body unread: (a) a plain asyncio server, the least a Python server can
do; (b) uvicorn (the service's server) with a bare ASGI app that sends the 429 at once, no
model, no middleware. Bursts of 50, 200 and 500 requests of 4 views (the same bodies as
`bench/overload.py`) each, at once, from one asyncio client on the same cores. What they take
is what no admission rule inside the app can take away.

    .venv/bin/python bench/refusal_floor.py --out bench/results/refusal_floor.md
"""

import argparse
import asyncio
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.overload import Body, Row, bodies, burst  # noqa: E402
from bench.serve_load import free_port, machine, render_pool  # noqa: E402

PLAIN = '''
import asyncio, sys

async def refuse(reader, writer):
    try:
        await reader.readuntil(b"\\r\\n\\r\\n")
        writer.write(b"HTTP/1.1 429 Too Many Requests\\r\\nContent-Length: 2\\r\\n"
                     b"Retry-After: 1\\r\\nConnection: close\\r\\n\\r\\n{}")
        await writer.drain()
    except (OSError, asyncio.IncompleteReadError):
        pass
    writer.close()

async def main():
    server = await asyncio.start_server(refuse, "127.0.0.1", int(sys.argv[1]), backlog=2048)
    await server.serve_forever()

asyncio.run(main())
'''

BARE_ASGI = '''
async def app(scope, receive, send):
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 429,
                "headers": [(b"retry-after", b"1"), (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": b"{}"})
'''


def wait_for_port(port: int, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError("the server did not start")


def bursts(label: str, cmd: list[str], port: int, cwd: Path, sizes: list[int],
           requests: list[Body]) -> list[str]:
    proc = subprocess.Popen(cmd, cwd=cwd)
    rows = []
    try:
        wait_for_port(port, proc)
        for size in sizes:
            outcomes, wall = asyncio.run(burst(port, requests, size))
            row = Row(label, size, 0.0, 0.0, outcomes, wall)  # overload.py's percentiles
            p99, p99_sent = row.p(429, 99), row.p(429, 99, sent=True)
            rows.append(f"| {label} | {size} | {row.count(429)} | "
                        + (f"{1000 * p99:.0f} | {1000 * p99_sent:.0f}" if p99 is not None
                           and p99_sent is not None else "- | -") + f" | {wall:.2f} |")
            print(rows[-1], flush=True)
            time.sleep(1.0)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bursts", default="50,200,500")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    sizes = [int(s) for s in args.bursts.split(",")]
    pool, source = render_pool(4, 0, (640, 480))
    requests = bodies(pool, "default")
    head = ["| server | burst | 429 | 429 p99 ms | 429 p99 from the first byte ms | wall s |",
            "|---|---:|---:|---:|---:|---:|"]
    print("\n".join(head), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "bare_asgi.py").write_text(BARE_ASGI)
        port = free_port()
        rows = bursts("plain asyncio", [sys.executable, "-c", PLAIN, str(port)], port,
                      Path(tmp), sizes, requests)
        port = free_port()
        rows += bursts("uvicorn, bare ASGI app", [
            sys.executable, "-m", "uvicorn", "bare_asgi:app", "--port", str(port),
            "--log-level", "warning"], port, Path(tmp), sizes, requests)
    text = (f"Machine: {machine()}. Bodies: {source}, 4 views a request (as bench/overload.py)."
            "\n\n" + "\n".join(head + rows) + "\n")
    if args.out is not None:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
