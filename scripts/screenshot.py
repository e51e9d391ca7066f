#!/usr/bin/env python3
"""Screenshot a servoscope recording the way a user sees it, headless, after it has loaded.

Serves the Rerun web viewer (`rerun --web-viewer`) and the recording (over HTTP), opens the
viewer on the file in the system Chromium through Playwright (software WebGL: SwiftShader),
waits until the page stops changing, and saves a PNG.

Needs (once):
    apt-get install -y chromium
    pip install rerun-sdk==0.36.3 playwright

Usage:
    scripts/screenshot.py RECORDING.rrd OUT.png [--size 1600x1000] [--timeout 600]
                          [--click X,Y ...]

`--click X,Y` clicks there once the recording is in (a tab, a page of image planes), in
viewport pixels, then waits for the page to settle again. A 12-run comparison (19 MB) takes
about 130 s to load on a 2-core machine with software rendering.

A tool for people (the README's screenshots come from it), not part of CI. The web viewer
is used rather than the native one because it waits for the data: the native viewer's
`--screenshot-to` captures within the first second, before a recording of a few MB is in.
"""

import argparse
import functools
import hashlib
import http.server
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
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


class _CorsFileHandler(http.server.SimpleHTTPRequestHandler):
    """Serves one directory to the viewer's page (another origin), quietly."""

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args):
        pass


def serve_directory(directory: str) -> http.server.ThreadingHTTPServer:
    """Serves `directory` on a free loopback port in a background thread."""
    handler = functools.partial(_CorsFileHandler, directory=directory)
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def wait_until_settled(page, started: float, settle_s: float, timeout_s: float) -> bytes:
    """Screenshots once a second until `settle_s` seconds have passed without change (and at
    least 10 s since `started`); returns the last screenshot."""
    last_hash, stable_since = None, None
    while True:
        time.sleep(1.0)
        shot = page.screenshot()
        digest = hashlib.sha256(shot).hexdigest()
        now = time.monotonic()
        if digest != last_hash:
            last_hash, stable_since = digest, now
        elif now - stable_since >= settle_s and now - started > 10:
            return shot
        if now - started > timeout_s:
            print(
                f"warning: the page was still changing after {timeout_s:.0f} s; saving it as it is",
                file=sys.stderr,
            )
            return shot


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", help="the .rrd file to show")
    parser.add_argument("out", help="the PNG to write")
    parser.add_argument("--size", default="1600x1000", help="viewport WIDTHxHEIGHT (default 1600x1000)")
    parser.add_argument(
        "--timeout", type=float, default=600.0, help="give up after this many seconds (default 600)"
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=10.0,
        help="the page counts as loaded when it has not changed for this many seconds (default 10)",
    )
    parser.add_argument(
        "--click",
        action="append",
        default=[],
        metavar="X,Y",
        help="click at viewport pixel X,Y after loading (repeatable, in order)",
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
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "BROWSER": "true"},  # do not open a browser of its own
        start_new_session=True,
    )
    # The viewer fetches the file over HTTP: three times faster to load than the same file
    # streamed through `rerun --web-viewer FILE`'s gRPC proxy (130 s against 387 s for 19 MB).
    files = serve_directory(os.path.dirname(os.path.abspath(args.recording)))
    try:
        base = f"http://127.0.0.1:{web_port}"
        wait_for_http(base, 30)
        name = urllib.parse.quote(os.path.basename(args.recording))
        source = f"http://127.0.0.1:{files.server_address[1]}/{name}"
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
            shot = wait_until_settled(page, started, args.settle, args.timeout)
            for click in args.click:
                x, y = (float(v) for v in click.split(","))
                page.mouse.click(x, y)
                shot = wait_until_settled(page, time.monotonic(), args.settle, args.timeout)
            with open(args.out, "wb") as f:
                f.write(shot)
            browser.close()
        print(f"{args.out}: {width}x{height}, loaded after {time.monotonic() - started:.0f} s")
    finally:
        files.shutdown()
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
