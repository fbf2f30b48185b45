"""Rerun's web viewer in headless Chromium, for tests and the docs' screenshots.

:func:`serve_rrd` hosts a recording with ``rerun --serve-web FILE`` (the viewer page and a Rerun
relay that serves the file), :class:`Chromium` opens the page in Debian's headless ``chromium``
with a software GL (SwiftShader) and takes screenshots over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: JSON messages ending in a NUL byte on file descriptors 3 and 4), so
nothing beyond the standard library is needed. The viewer is a WebAssembly application that
keeps drawing: a screenshot is taken after a wait in wall time, not at a load event.

:meth:`Chromium.viewer_state` reads what the viewer holds (each recording's timelines with
their ranges, its time cursor and play state) from the page's viewer handle
(``window._handle.viewer_state()``: an encoded ``GetViewerStateResponse`` of Rerun's viewer
control API, decoded here from the protobuf wire format by field number); :meth:`Chromium.frames`
counts the page's animation frames (``requestAnimationFrame`` callbacks: about 60 a second while
its main thread has time between the viewer's work, fewer while the viewer is busy).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote

RERUN = Path(sys.executable).with_name("rerun")


def chromium() -> str | None:
    """Debian's ``chromium`` (``make install-test`` installs it), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"rerun exited with code {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on port {port} after {timeout_s:g} s")


@contextmanager
def serve_rrd(rrd: Path | None, log: Path):
    """``rerun --serve-web [rrd]`` on free ports; yields the viewer page's URL (with the relay's
    ``rerun+http://.../relay`` URL as its ``url`` parameter) and the relay's URL."""
    web, grpc = free_port(), free_port()
    with open(log, "wb") as fh:
        proc = subprocess.Popen([str(RERUN), "--serve-web", *([str(rrd)] if rrd else []), "--web-viewer-port",
                                 str(web), "--port", str(grpc)], stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_port(web, proc, 30)
        _wait_port(grpc, proc, 30)
        relay = f"rerun+http://127.0.0.1:{grpc}/relay"
        yield f"http://127.0.0.1:{web}/?url={quote(relay, safe='')}", relay
    finally:
        stop_group(proc)


def stop_group(proc: subprocess.Popen) -> None:
    """End ``proc`` and its children: ``.venv/bin/rerun`` is a Python shim that runs the real
    binary as its child, so the process is started in a session of its own and its group ends."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue


def _varint(b: bytes, i: int) -> tuple[int, int]:
    r = shift = 0
    while True:
        c = b[i]
        i += 1
        r |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return r, i


def protobuf_fields(b: bytes) -> dict[int, list]:
    """The fields of a protobuf message by number, each a list of its values: ints for varint and
    fixed-size fields, bytes for length-delimited ones (decode nested messages again)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(b, i)
        elif wire == 1:
            v, i = int.from_bytes(b[i:i + 8], "little"), i + 8
        elif wire == 5:
            v, i = int.from_bytes(b[i:i + 4], "little"), i + 4
        elif wire == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        else:
            raise ValueError(f"protobuf wire type {wire} at byte {i}")
        out.setdefault(num, []).append(v)
    return out


PLAY_STATES = {1: "paused", 2: "playing", 3: "following"}


def parse_viewer_state(raw: bytes) -> dict[str, dict]:
    """Per open recording (store id ``Recording:APP:ID``): ``timelines`` {name: (start, end)}
    (ns for temporal timelines; None while empty), ``cursor`` (timeline, time or None) and
    ``play_state`` (paused, playing, following or None), from an encoded GetViewerStateResponse
    (recordings are field 3; ViewerRecording: 1 store id, 2 timelines, 3 time cursor, 5 play
    state; ViewerTimeline: 1 timeline (1 name), 3 time range (1 start, 2 end), zeros omitted)."""
    out = {}
    for rec in protobuf_fields(raw).get(3, []):
        f = protobuf_fields(rec)
        timelines = {}
        for tl in f.get(2, []):
            t = protobuf_fields(tl)
            name = protobuf_fields(t[1][0]).get(1, [b""])[0].decode() if 1 in t else ""
            rng = protobuf_fields(t[3][0]) if 3 in t else None
            timelines[name] = (rng.get(1, [0])[0], rng.get(2, [0])[0]) if rng is not None else None
        cursor = None
        if 3 in f:
            c = protobuf_fields(f[3][0])
            name = protobuf_fields(c[1][0]).get(1, [b""])[0].decode() if 1 in c else ""
            cursor = (name, protobuf_fields(c[3][0]).get(1, [0])[0] if 3 in c else None)
        out[f.get(1, [b""])[0].decode()] = {"timelines": timelines, "cursor": cursor,
                                            "play_state": PLAY_STATES.get(f[5][0]) if 5 in f else None}
    return out


class Chromium:
    """Headless Chromium driven over ``--remote-debugging-pipe``: one page, screenshots as PNG."""

    def __init__(self, width: int = 1600, height: int = 1000, log: Path | None = None):
        exe = chromium()
        if exe is None:
            raise RuntimeError("chromium is not installed")
        r_cmd, w_cmd = os.pipe()  # we write commands, chromium reads fd 3
        r_out, w_out = os.pipe()  # chromium writes fd 4, we read
        self._log = open(log, "wb") if log else subprocess.DEVNULL
        args = [exe, "--headless", "--no-sandbox", "--remote-debugging-pipe", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-first-run", "--mute-audio",
                f"--window-size={width},{height}", "--hide-scrollbars", "about:blank"]
        # bash (dash takes one-digit fds only) moves the pipe ends to fds 3 and 4, then becomes chromium.
        self.proc = subprocess.Popen(
            ["bash", "-c", f'exec "$@" 3<&{r_cmd} 4>&{w_out}' + "".join(f" {fd}<&-" for fd in (r_cmd, w_out)
                                                                     if fd > 4), "bash", *args],
            pass_fds=(r_cmd, w_out), stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log,
            start_new_session=True)  # a session of its own: cpu_s() counts its processes only
        os.close(r_cmd)
        os.close(w_out)
        self._w = os.fdopen(w_cmd, "wb", buffering=0)
        self._r = os.fdopen(r_out, "rb", buffering=0)
        self._buf = b""
        self._id = 0
        self.width, self.height = width, height
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
        self.call("Page.enable", session=True)
        self.call("Emulation.setDeviceMetricsOverride", session=True, width=width, height=height,
                  deviceScaleFactor=1, mobile=False)

    def _read_message(self, timeout_s: float) -> dict:
        import select

        deadline = time.monotonic() + timeout_s
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError("no answer from chromium")
            chunk = self._r.read(1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed its DevTools pipe")
            self._buf += chunk
        msg, _, self._buf = self._buf.partition(b"\0")
        return json.loads(msg)

    def call(self, method: str, session: bool = False, timeout_s: float = 60.0, **params) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        self._w.write(json.dumps(msg).encode() + b"\0")
        while True:
            ans = self._read_message(timeout_s)
            if ans.get("id") == self._id:
                if "error" in ans:
                    raise RuntimeError(f"{method}: {ans['error']}")
                return ans.get("result", {})

    def open(self, url: str) -> None:
        self.call("Page.navigate", session=True, url=url)

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", session=True, expression=expression,
                         returnByValue=True).get("result", {}).get("value")

    def viewer_ready(self) -> bool:
        """The Rerun viewer on the page has started (its handle is there)."""
        return bool(self.evaluate("typeof window._handle !== 'undefined'"))

    def viewer_state(self) -> dict[str, dict]:
        """What the viewer holds now (:func:`parse_viewer_state`); empty before it has started."""
        js = ("(() => { if (typeof window._handle === 'undefined') return ''; const u = window._handle.viewer_state();"
              " let s = ''; for (let i = 0; i < u.length; i += 8192)"
              " s += String.fromCharCode.apply(null, u.subarray(i, i + 8192)); return btoa(s); })()")
        b64 = self.evaluate(js)
        return parse_viewer_state(base64.b64decode(b64)) if b64 else {}

    def frames(self) -> int:
        """The page's animation frames since the first call (a requestAnimationFrame counter: about
        60 a second while the main thread is free, fewer while the viewer ingests or draws)."""
        return int(self.evaluate("(() => { if (window._mtst_frames === undefined) { window._mtst_frames = 0;"
                                 " (function f() { window._mtst_frames++; requestAnimationFrame(f); })(); }"
                                 " return window._mtst_frames; })()") or 0)

    def cpu_s(self) -> float:
        """CPU time [s] Chromium's processes (the browser, its renderer and GPU processes: all
        of this session's) have used so far."""
        import subprocess as sp

        sid = os.getsid(self.proc.pid)
        total = 0
        for line in sp.run(["ps", "-eo", "sid=,pid="], capture_output=True, text=True).stdout.split("\n"):
            parts = line.split()
            if len(parts) == 2 and int(parts[0]) == sid:
                try:
                    stat = Path(f"/proc/{parts[1]}/stat").read_text().rsplit(")", 1)[1].split()
                    total += int(stat[11]) + int(stat[12])
                except (OSError, IndexError, ValueError):
                    continue
        return total / os.sysconf("SC_CLK_TCK")

    def screenshot(self, path: Path) -> Path:
        data = self.call("Page.captureScreenshot", session=True, format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=10)
        except Exception:  # noqa: BLE001 - it is going anyway
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._w.close()
        self._r.close()
        if self._log is not subprocess.DEVNULL:
            self._log.close()

    def __enter__(self) -> "Chromium":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
