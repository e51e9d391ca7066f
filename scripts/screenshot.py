#!/usr/bin/env python3
"""Screenshot a servoscope recording the way a user sees it, headless, after it has loaded.

Serves the recording with the Rerun web viewer (`rerun --web-viewer FILE.rrd`), opens the
viewer in the system Chromium through Playwright (software WebGL: SwiftShader), waits until
the page stops changing, and saves a PNG.

Needs (once):
    apt-get install -y chromium
    pip install rerun-sdk==0.36.3 playwright

Usage:
    scripts/screenshot.py RECORDING.rrd OUT.png [--size 1600x1000] [--timeout 180]

A tool for people (the README's screenshots come from it), not part of CI. The web viewer
is used rather than the native one because it waits for the data: the native viewer's
`--screenshot-to` captures within the first second, before a recording of a few MB is in.
"""

import argparse
import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_http(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url, timeout=2).read(1)
            return
        except OSError:
            time.sleep(0.3)
    raise SystemExit(f"the web viewer did not answer at {url} within {timeout_s:.0f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", help="the .rrd file to show")
    parser.add_argument("out", help="the PNG to write")
    parser.add_argument("--size", default="1600x1000", help="viewport WIDTHxHEIGHT (default 1600x1000)")
    parser.add_argument(
        "--timeout", type=float, default=180.0, help="give up after this many seconds (default 180)"
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=6.0,
        help="the page counts as loaded when it has not changed for this many seconds (default 6)",
    )
    args = parser.parse_args()

    if not os.path.isfile(args.recording):
        raise SystemExit(f"no such recording: {args.recording}")
    rerun = shutil.which("rerun")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if rerun is None:
        raise SystemExit("`rerun` is not on PATH: pip install rerun-sdk==0.36.3")
    if chromium is None:
        raise SystemExit("no system Chromium: apt-get install -y chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise SystemExit("Playwright is missing: pip install playwright")
    width, height = (int(v) for v in args.size.lower().split("x"))

    grpc_port, web_port = free_port(), free_port()
    server = subprocess.Popen(
        [
            rerun,
            "--web-viewer",
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
            args.recording,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "BROWSER": "true"},  # do not open a browser of its own
        start_new_session=True,
    )
    try:
        base = f"http://127.0.0.1:{web_port}"
        wait_for_http(base, 30)
        source = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        url = f"{base}/?url={urllib.parse.quote(source, safe='')}"
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=chromium,
                args=[
                    "--no-sandbox",
                    "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                    "--no-first-run",
                ],
            )
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            started = time.monotonic()
            last_hash, stable_since = None, None
            while True:
                time.sleep(1.0)
                shot = page.screenshot()
                digest = hashlib.sha256(shot).hexdigest()
                now = time.monotonic()
                if digest != last_hash:
                    last_hash, stable_since = digest, now
                elif now - stable_since >= args.settle and now - started > 10:
                    break
                if now - started > args.timeout:
                    print(
                        f"warning: the page was still changing after {args.timeout:.0f} s; saving it as it is",
                        file=sys.stderr,
                    )
                    break
            with open(args.out, "wb") as f:
                f.write(shot)
            browser.close()
        print(f"{args.out}: {width}x{height}, loaded after {time.monotonic() - started:.0f} s")
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
