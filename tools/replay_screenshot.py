"""Screenshot `arena replay --web` in a real browser: headless Chromium over the DevTools protocol.

    python tools/replay_screenshot.py [--out docs/img/replay_web.png] [--timeout 150]

A manual check (issue 13), too slow for CI: it plays a tiny recorded tournament (`arena
tournament -e random -e still --games 1 --record all`, `env.max_steps` set low) into a temporary
league database, serves the game with `arena replay 1 --web` (a subprocess, so the served page
and link are the command's own), loads the link it prints in headless Chromium (WebGL on
SwiftShader, `--enable-unsafe-swiftshader`, no GPU needed) and polls until the viewer has
started, holds the recording and has drawn it, then saves a PNG and prints what it checked.
Whether the layout is right (the 3D arena with floor, walls and both fighters, the head
cameras, the score and reward plots, the event log; see `matches.recorder.Recorder.blueprint`)
is for a person to judge from the PNG.

Needs, besides arena: Chromium (Debian: `apt-get install chromium-headless-shell`, or
`chromium`; `--chromium PATH` for another) and the `websockets` client (`pip install
websockets`), a requirement of this tool only. Every process it starts (the tournament, the
viewer server, Chromium) is stopped when it ends, on error too. Exit status 0 when every check
passed, 1 otherwise (the last screenshot is saved either way).
"""

from __future__ import annotations

import argparse
import base64
import io
import itertools
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from contextlib import ExitStack
from pathlib import Path

import numpy as np

#: the `arena` command line, run by this interpreter (so PYTHONPATH and the venv carry over)
ARENA = [sys.executable, "-c", "from arena.cli import app; app()"]
#: the views of `matches.recorder.Recorder.blueprint` for a swordfight, by name
VIEWS = ("arena", "red camera", "blue camera", "score", "reward red", "reward blue", "events")
VIEWS += ("match",)
#: the viewer page's JS: has the app started (`on_app_started` sets `window._handle`), has it
#: panicked, is a loading or error message on show in place of the canvas, and the viewer's
#: state (the Viewer Control API's encoded `GetStateResponse`: the open recording, its views)
PAGE_STATE_JS = """(() => {
  const h = window._handle, t = document.getElementById("center_text");
  return JSON.stringify({
    started: !!h,
    panicked: !!(h && h.has_panicked()),
    message: t && t.classList.contains("visible") ? t.innerText.trim() : "",
    state: h ? Array.from(h.viewer_state()) : [],
  });
})()"""


def free_port() -> int:
    """A TCP port free on the loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen, name: str) -> None:
    """Stop `proc` and its process group (it was started in a session of its own)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        except ProcessLookupError:
            pass
    # the group's other members (rerun's server under `arena replay`) may outlive its leader
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    print(f"stopped {name} (pid {proc.pid})")


def record(tmp: Path, entrants: list[str], max_steps: int) -> Path:
    """Play a one-game tournament recorded into `tmp`; return its league database."""
    db = tmp / "arena.db"
    cmd = [*ARENA, "tournament", *itertools.chain(*(("-e", e) for e in entrants))]
    cmd += ["--games", "1", "--record", "all", "--db", str(db)]
    cmd += ["--set", f"env.max_steps={max_steps}"]
    subprocess.run(cmd, cwd=tmp, check=True, stdout=subprocess.DEVNULL, timeout=600)
    return db


def serve(db: Path, log: Path, timeout: float) -> tuple[subprocess.Popen, str]:
    """Start `arena replay 1 --web` on free ports; return it and the link it printed."""
    cmd = [*ARENA, "replay", "1", "--db", str(db), "--web"]
    cmd += ["--port", str(free_port()), "--grpc-port", str(free_port())]
    with log.open("w") as out:  # the child writes to its own copy of the file
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout
    url = None
    while time.monotonic() < deadline and proc.poll() is None:
        text = log.read_text()
        url = url or next(iter(re.findall(r"open (http://\S+)", text)), None)
        if url and "Listening for gRPC" in text:  # rerun's server is up, not only the print
            return proc, url
        time.sleep(0.5)
    stop(proc, "arena replay --web")
    raise RuntimeError(f"`arena replay --web` printed no link and server:\n{log.read_text()}")


def chromium_binary(given: str | None) -> str:
    """The Chromium to drive: `given`, else Debian's headless shell, else full Chromium."""
    for name in (given, "chromium-headless-shell", "chromium", "chromium-browser"):
        if name and (path := shutil.which(name)):
            return path
    raise RuntimeError("no Chromium found: apt-get install chromium-headless-shell, or --chromium")


def start_chromium(binary: str, profile: Path, size: tuple[int, int], log: Path) -> tuple:
    """Start headless Chromium with a DevTools port; return it and its first page's socket URL."""
    cmd = [binary, "--headless", "--remote-debugging-port=0", f"--user-data-dir={profile}"]
    # WebGL on the CPU: Chromium only offers SwiftShader's WebGL with this flag since 2024
    cmd += ["--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist"]
    cmd += [f"--window-size={size[0]},{size[1]}", "--hide-scrollbars", "--no-first-run"]
    cmd += ["--no-sandbox"] if os.geteuid() == 0 else []  # root cannot use Chromium's sandbox
    with log.open("w") as out:
        proc = subprocess.Popen(
            [*cmd, "about:blank"], stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    port_file = profile / "DevToolsActivePort"
    for _ in range(120):
        if port_file.exists() and port_file.read_text().count("\n") >= 1:
            port = int(port_file.read_text().split()[0])
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t["type"] == "page"]
            if pages:
                return proc, pages[0]["webSocketDebuggerUrl"]
        if proc.poll() is not None:
            break
        time.sleep(0.5)
    stop(proc, "chromium")
    raise RuntimeError(f"Chromium did not open its DevTools port:\n{log.read_text()[-3000:]}")


class DevTools:
    """A minimal Chrome DevTools Protocol client on one page: commands and the console."""

    def __init__(self, ws):
        self.ws = ws  # a websockets.sync.client connection
        self.ids = itertools.count(1)
        self.console: list[str] = []

    def call(self, method: str, timeout: float = 60, **params) -> dict:
        """Send one command; return its result (events met meanwhile go to `console`)."""
        i = next(self.ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
            self._event(msg)

    def _event(self, msg: dict) -> None:
        p = msg.get("params", {})
        if msg.get("method") == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
            self.console.append(f"console.{p['type']}: {text}")
        elif msg.get("method") == "Runtime.exceptionThrown":
            self.console.append(f"exception: {p['exceptionDetails'].get('text')}")
        elif msg.get("method") == "Log.entryAdded":
            e = p["entry"]
            self.console.append(f"{e['level']}: {e['text']} {e.get('url', '')}".rstrip())

    def evaluate(self, js: str):
        return self.call("Runtime.evaluate", expression=js, returnByValue=True)["result"].get(
            "value"
        )

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])


def pixels(png: bytes) -> np.ndarray:
    """The PNG as an (H, W, 3) uint8 array."""
    from PIL import Image  # pillow comes with matplotlib, an arena dependency

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def has_string(message: bytes, text: str) -> bool:
    """Whether the encoded protobuf `message` holds the string field `text` (under 128 bytes:
    a one-byte length, then the bytes)."""
    raw = text.encode()
    return bytes([len(raw)]) + raw in message


def colours(img: np.ndarray) -> int:
    """Distinct colours in the picture: about 300 on the loading page, 1,000 on the welcome
    page, 5,000 with the recording's views drawn."""
    return len(np.unique(img.reshape(-1, 3), axis=0))


def load_and_wait(dt: DevTools, url: str, timeout: float, poll: float) -> tuple[bytes, dict]:
    """Load `url`, then poll until the viewer started, holds the recording and its picture has
    settled (two screenshots in a row alike); return the last screenshot and what was seen."""
    for domain in ("Page", "Runtime", "Log"):
        dt.call(f"{domain}.enable")
    dt.call("Page.navigate", url=url)
    t0 = time.monotonic()
    seen = {"started_s": None, "recording_s": None, "settled_s": None}
    last = None
    while True:
        time.sleep(poll)
        now = time.monotonic() - t0
        page = json.loads(dt.evaluate(PAGE_STATE_JS) or "{}")
        png = dt.screenshot()
        img = pixels(png)
        seen.update(page=page, message=page.get("message", ""), panicked=page.get("panicked"))
        if page.get("started") and seen["started_s"] is None:
            seen["started_s"] = now
        state = bytes(page.get("state", []))
        seen["views"] = [v for v in VIEWS if has_string(state, v)]
        # the state names the open recording (the welcome page has none)
        if b"app_id=arena" in state and seen["recording_s"] is None:
            seen["recording_s"] = now
        if seen["recording_s"] is not None and last is not None:
            diff = float(np.abs(img.astype(int) - last.astype(int)).mean())
            if diff < 0.5:
                seen["settled_s"] = now
        last = img
        print(
            f"  {now:5.0f} s: started {bool(page.get('started'))}, recording "
            f"{seen['recording_s'] is not None}, views {len(seen['views'])}/{len(VIEWS)}, "
            f"page text {seen['message'][:40]!r}",
            flush=True,
        )
        if seen["settled_s"] is not None or page.get("panicked") or now > timeout:
            return png, seen


def main() -> int:
    """Record, serve, load in Chromium, screenshot; print the checks."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("docs/img/replay_web.png"))
    p.add_argument("--timeout", type=float, default=150, help="seconds to wait for the viewer")
    p.add_argument("--poll", type=float, default=5, help="seconds between screenshots")
    p.add_argument("--size", default="1600x900", help="browser window, WIDTHxHEIGHT")
    p.add_argument("--entrant", "-e", action="append", help="entrants (default: random, still)")
    p.add_argument("--max-steps", type=int, default=100, help="env.max_steps of the game")
    p.add_argument("--chromium", help="Chromium binary (default: chromium-headless-shell)")
    p.add_argument("--keep", action="store_true", help="keep the temporary directory")
    args = p.parse_args()
    from websockets.sync.client import connect  # a requirement of this tool only

    size = tuple(int(v) for v in args.size.split("x"))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill still stops our processes
    binary = chromium_binary(args.chromium)

    with ExitStack() as stack:
        tmp = Path(tempfile.mkdtemp(prefix="replay_shot_"))
        if not args.keep:
            stack.callback(shutil.rmtree, tmp, ignore_errors=True)
        t = time.monotonic()
        db = record(tmp, args.entrant or ["random", "still"], args.max_steps)
        print(f"recorded a game in {time.monotonic() - t:.0f} s: {db}")
        server, url = serve(db, tmp / "replay.log", timeout=60)
        stack.callback(stop, server, "arena replay --web and rerun's server")
        print(f"arena replay 1 --web printed: {url}")
        browser, ws_url = start_chromium(binary, tmp / "profile", size, tmp / "chromium.log")
        stack.callback(stop, browser, "chromium")
        dt = DevTools(stack.enter_context(connect(ws_url, max_size=None, open_timeout=30)))
        version = dt.call("Browser.getVersion")["product"]
        print(f"{version} ({binary}), window {size[0]}x{size[1]}; waiting up to {args.timeout:g} s")
        png, seen = load_and_wait(dt, url, args.timeout, args.poll)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(png)
        n_colours = colours(pixels(png))
        gl = dt.evaluate(
            "(() => { const g = document.createElement('canvas').getContext('webgl2');"
            " const d = g && g.getExtension('WEBGL_debug_renderer_info');"
            " return g ? g.getParameter(d ? d.UNMASKED_RENDERER_WEBGL : g.RENDERER) : 'none'; })()"
        )
        checks = {
            "the viewer app started": seen["started_s"] is not None,
            "it did not panic": not seen["panicked"],
            "it opened the recording (not the welcome page)": seen["recording_s"] is not None,
            f"the blueprint's {len(VIEWS)} views are open": seen["views"] == list(VIEWS),
            "no loading or error text over the canvas": seen["started_s"] is not None
            and not seen["message"],
            "the picture settled (two screenshots alike)": seen["settled_s"] is not None,
            "the views are drawn (over 2,500 colours)": n_colours > 2500,
        }
        print(f"WebGL renderer: {gl}")
        when = {
            k: "never" if v is None else f"{v:.0f} s" for k, v in seen.items() if k[-2:] == "_s"
        }
        print(
            "after navigation: started {started_s}, recording open {recording_s}, "
            "picture settled {settled_s}".format(**when)
        )
        print(f"{n_colours} distinct colours in the screenshot")
        print(f"views open: {', '.join(seen['views']) or 'none'}")
        errors = [c for c in dt.console if c.startswith(("console.error", "exception", "error"))]
        offline = [c for c in errors if "ERR_NAME_NOT_RESOLVED" in c or "Failed to fetch" in c]
        if offline:  # the viewer reaches for hosts on the internet; harmless without one
            unresolved = [c for c in offline if "ERR_NAME_NOT_RESOLVED" in c]
            hosts = sorted({h for c in unresolved for h in re.findall(r"https?://([^/\s]+)", c)})
            print(f"browser: {len(offline)} failed fetches (no network here): {', '.join(hosts)}")
        for line in [c for c in errors if c not in offline][:10]:
            print(f"browser {line[:200]}")
        for what, ok in checks.items():
            print(f"{'ok  ' if ok else 'FAIL'} {what}")
        print(f"saved {args.out} ({len(png) / 1024:.0f} KB)")
        return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
