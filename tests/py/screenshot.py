"""Opens a URL in headless Chromium and saves a screenshot once the page has drawn something of
a given colour (or at the deadline), through the DevTools protocol.

Chromium's own `--screenshot` takes the picture at the load event, which for the Rerun web
viewer is before its wasm has compiled (a dark page with "Loading Application Bundle"); its
`--virtual-time-budget` does not wait for that compilation either. Here the page runs in real
time and is photographed every second until it shows the colour.

usage: python screenshot.py URL OUT.png DEADLINE_S R,G,B MIN_PIXELS
BEAMFLOW_CLICK="x,y;x,y" clicks those points (CSS pixels) once, half-way to the deadline (to
open a tab of the viewer before the picture).
Prints one JSON line: {"seconds": .., "pixels": .., "shots": ..}. Exit 1 if Chromium does not
start or the page cannot be photographed (a page that never shows the colour is not an error
here: the caller decides).
"""

import base64
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request

import websocket  # websocket-client
from PIL import Image

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=" + os.environ.get("BEAMFLOW_WINDOW", "1280,800"),
    "--remote-debugging-port=0",
    "--remote-allow-origins=*",
    # A headless page counts as hidden: without these its timers and frames are throttled and
    # the viewer takes in its stream only when a screenshot asks for a frame.
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
]


def close_to(pixel, rgb, tol=60):
    return all(abs(int(a) - b) <= tol for a, b in zip(pixel[:3], rgb))


def count(png: bytes, rgb) -> int:
    img = Image.open(io.BytesIO(png)).convert("RGB")
    return sum(1 for p in img.get_flattened_data() if close_to(p, rgb))


def main() -> int:
    url, out, deadline_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
    rgb = [int(c) for c in sys.argv[4].split(",")]
    min_pixels = int(sys.argv[5])
    chromium = os.environ.get("BEAMFLOW_CHROMIUM", "chromium")
    # The profile is removed by hand after Chromium's whole process group is gone: Chromium's
    # helpers (zygote, GPU, renderer) outlive a killed browser process for a moment and go on
    # writing into the profile, which made a plain TemporaryDirectory fail its cleanup.
    profile = tempfile.mkdtemp(prefix="beamflow-chromium-")
    log_path = os.path.join(profile, "stderr.log")
    log = open(log_path, "w")
    proc = subprocess.Popen(
        [chromium, *FLAGS, f"--user-data-dir={os.path.join(profile, 'user-data')}", "about:blank"],
        stdout=subprocess.DEVNULL,
        # To a file, not a pipe: a pipe nobody drains would block Chromium once it fills.
        stderr=log,
        start_new_session=True,
    )
    try:
        port = None
        start = time.monotonic()
        while port is None and time.monotonic() - start < 30:
            with open(log_path) as f:
                for line in f:
                    if "DevTools listening on ws://" in line:
                        port = int(line.split("ws://")[1].split("/")[0].rsplit(":", 1)[1])
            if port is None:
                if proc.poll() is not None:
                    break
                time.sleep(0.1)
        if port is None:
            with open(log_path) as f:
                sys.stderr.write(f.read()[-4000:])
            print(json.dumps({"error": "chromium did not open its DevTools port"}))
            return 1
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        page = next(p for p in pages if p["type"] == "page")
        ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30)
        ids = iter(range(1, 1 << 30))

        def call(method, **params):
            i = next(ids)
            ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(ws.recv())
                if msg.get("id") == i:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg["result"]

        call("Page.enable")
        t0 = time.monotonic()
        try:
            call("Page.navigate", url=url)
        except websocket.WebSocketTimeoutException:
            pass  # the navigation goes on; the screenshots below wait for it
        shots, pixels, png = 0, 0, b""
        clicks = [
            tuple(float(v) for v in xy.split(","))
            for xy in os.environ.get("BEAMFLOW_CLICK", "").split(";")
            if xy
        ]
        while True:
            time.sleep(1.0)
            if clicks and time.monotonic() - t0 > deadline_s / 2:
                for x, y in clicks:
                    for kind in ("mousePressed", "mouseReleased"):
                        call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)
                clicks = []
            try:
                shot = call("Page.captureScreenshot", format="png")
            except (websocket.WebSocketTimeoutException, RuntimeError) as e:
                # The page is too busy to answer (a loaded machine compiling the wasm), or not
                # yet committed ("Not attached to an active page"): ask again until the
                # deadline, then keep the last picture if there is one. A late answer to this
                # call is skipped by its id.
                print(f"no screenshot at {time.monotonic() - t0:.1f} s: {e!r}", file=sys.stderr)
                if time.monotonic() - t0 > deadline_s:
                    break
                continue
            png = base64.b64decode(shot["data"])
            shots += 1
            pixels = count(png, rgb)
            with open(out, "wb") as f:
                f.write(png)
            print(f"shot {shots} at {time.monotonic() - t0:.1f} s: {pixels} pixels", file=sys.stderr)
            if pixels >= min_pixels or time.monotonic() - t0 > deadline_s:
                break
        if not png:
            print(json.dumps({"error": "no screenshot was taken"}))
            return 1
        with open(out, "wb") as f:
            f.write(png)
        print(json.dumps({"seconds": round(time.monotonic() - t0, 1), "pixels": pixels, "shots": shots}))
        return 0
    finally:
        stop(proc)
        log.close()
        shutil.rmtree(profile, ignore_errors=True)


def stop(proc):
    """Ends Chromium and every helper process it started (they share its session)."""
    for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            continue
        # The browser is gone; wait for its helpers too, so that none writes into the profile.
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)


if __name__ == "__main__":
    sys.exit(main())
