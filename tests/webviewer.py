"""Rerun's web viewer in headless Chromium, for tests and the docs' screenshots.

:func:`serve_rrd` hosts a recording with ``rerun --serve-web FILE`` (the viewer page and a Rerun
relay that serves the file), :class:`Chromium` opens the page in Debian's headless ``chromium``
with a software GL (SwiftShader) and takes screenshots over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: JSON messages ending in a NUL byte on file descriptors 3 and 4), so
nothing beyond the standard library is needed. The viewer is a WebAssembly application that
keeps drawing: a screenshot is taken after a wait in wall time, not at a load event.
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
            pass_fds=(r_cmd, w_out), stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log)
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
