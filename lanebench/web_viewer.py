"""Look at a run's ``.rrd`` the way users do: Rerun's web viewer in headless Chromium, screenshotted.

``rerun --serve-web`` serves the recording on free loopback ports; Playwright drives the system
Chromium with software WebGL (SwiftShader) and no network beyond 127.0.0.1. The viewer is
"ready" once its picture stops changing. Used by the browser test and by
``experiments/screenshots.py``; needs the ``playwright`` package (the ``dev`` extra) and a
Chromium binary (Debian: ``apt-get install chromium``).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from unittest.mock import patch

import cv2
import numpy as np

if TYPE_CHECKING:
    from playwright.sync_api import Page

CHROMIUM_CANDIDATES = ("chromium", "chromium-browser")
CHROMIUM_ARGS = (
    "--use-gl=angle",  # WebGL through ANGLE on SwiftShader: no GPU needed
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--proxy-server=127.0.0.1:1",  # nothing beyond loopback is reachable
    "--proxy-bypass-list=127.0.0.1;localhost",
)


class ViewerError(RuntimeError):
    """The web viewer could not be served, loaded or screenshotted (the message says which step)."""

    def __init__(self, message: str, image: np.ndarray | None = None) -> None:
        super().__init__(message)
        self.image = image  # the last screenshot taken, if any (to look at what the viewer showed)


@dataclass(frozen=True, repr=False)
class Shot:
    """One settled screenshot of the viewer showing one recording."""

    rrd: Path
    image: np.ndarray  # HxWx3 BGR uint8
    seconds: float  # from opening the page until the picture was stable

    def __repr__(self) -> str:
        return f"Shot({self.rrd}, {self.image.shape[1]}x{self.image.shape[0]}, settled after {self.seconds:.0f} s)"


def chromium_path() -> Path | None:
    """The system Chromium binary ($LANEBENCH_CHROMIUM, else on PATH), or None."""
    env = os.environ.get("LANEBENCH_CHROMIUM")
    if env:
        return Path(env) if Path(env).is_file() else None
    for name in CHROMIUM_CANDIDATES:
        found = shutil.which(name)
        if found:
            return Path(found)
    return None


def rerun_cli() -> Path | None:
    """The rerun CLI next to the running interpreter, else on PATH, or None."""
    local = Path(sys.executable).parent / "rerun"
    if local.is_file():
        return local
    found = shutil.which("rerun")
    return Path(found) if found else None


def _require_cli() -> Path:
    """The rerun CLI, or a ViewerError saying it is missing."""
    cli = rerun_cli()
    if cli is None:
        raise ViewerError("rerun CLI not found next to the Python interpreter or on PATH")
    return cli


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, proc: subprocess.Popen, deadline: float, log: Path) -> None:
    """Block until 127.0.0.1:port accepts connections; fail if the server exits or the deadline passes."""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ViewerError(f"rerun --serve-web exited with {proc.returncode}: {log.read_text()[-2000:]}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise ViewerError(f"rerun --serve-web did not listen on 127.0.0.1:{port} in time: {log.read_text()[-2000:]}")


@contextmanager
def serve(rrd: Path, *, timeout_s: float = 30.0) -> Iterator[str]:
    """Serve one .rrd with ``rerun --serve-web`` on free loopback ports; yield the viewer URL; stop the server."""
    rrd = Path(rrd)
    if not rrd.is_file():
        raise ViewerError(f"{rrd}: no such recording")
    cli = _require_cli()
    with tempfile.TemporaryDirectory(prefix="lanebench-viewer-") as tmp:
        # Own config dir: analytics off without touching the user's rerun settings.
        env = {**os.environ, "XDG_CONFIG_HOME": tmp}
        subprocess.run([str(cli), "analytics", "disable"], env=env, capture_output=True, timeout=timeout_s, check=False)
        grpc_port, web_port = free_port(), free_port()
        log = Path(tmp) / "server.log"
        cmd = [str(cli), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port), "--web-viewer-port", str(web_port)]
        with log.open("w") as out:
            # Own session: the `rerun` entry point is a Python wrapper around the real binary, so stop the whole group.
            proc = subprocess.Popen(
                [*cmd, str(rrd)], env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
            )
        try:
            deadline = time.monotonic() + timeout_s
            _wait_listening(web_port, proc, deadline, log)
            _wait_listening(grpc_port, proc, deadline, log)
            proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            yield f"http://127.0.0.1:{web_port}/?url={proxy}&renderer=webgl"
        finally:
            _stop_group(proc)


def _stop_group(proc: subprocess.Popen) -> None:
    """Stop the process group led by ``proc``: SIGTERM, up to 10 s for the leader, then SIGKILL whatever is left."""
    with suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    with suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    with suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def recording_entities(rrd: Path) -> list[str]:
    """Entity paths of the recording (not the blueprint) in an .rrd, from ``rerun rrd print``."""
    cli = _require_cli()
    res = subprocess.run([str(cli), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120, check=False)
    if res.returncode != 0:
        raise ViewerError(f"{rrd}: rerun rrd print failed: {res.stderr.strip()[-500:]}")
    store, paths = "", set()
    for line in res.stdout.splitlines():
        word = line.strip().rstrip(",")
        if word in ("Recording", "Blueprint"):
            store = word
        elif line.startswith("Chunk(") and " - /" in line and store == "Recording":
            paths.add(line.split(" - ")[1].strip())
    return sorted(paths)


def empty_twin(rrd: Path, out: Path) -> Path:
    """Write ``out``: ``rrd`` with every recorded entity dropped, i.e. its blueprint over empty views."""
    cli = _require_cli()
    drops = [arg for path in recording_entities(rrd) for arg in ("--drop-entity", path)]
    cmd = [str(cli), "rrd", "filter", *drops, "-o", str(out), str(rrd)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    if res.returncode != 0 or not Path(out).is_file():
        raise ViewerError(f"{rrd}: rerun rrd filter failed: {res.stderr.strip()[-500:]}")
    return Path(out)


def _decode(png: bytes) -> np.ndarray:
    """PNG bytes -> BGR image."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ViewerError("the browser returned a screenshot that is not a PNG")
    return img


def screenshots(
    rrds: Sequence[Path],
    *,
    size: tuple[int, int] = (1600, 900),
    timeout_s: float = 120.0,
    poll_s: float = 2.0,
    tolerance: float = 0.002,
    stable_polls: int = 2,
    chromium: Path | None = None,
) -> list[Shot]:
    """Serve each .rrd, open them side by side in one headless Chromium, return each one's settled picture.

    A page has settled when its viewer canvas is shown and ``stable_polls`` consecutive
    screenshots, ``poll_s`` apart, each differ from the one before in at most ``tolerance`` of
    their pixels. Everything is bounded by ``timeout_s``; a viewer that never settles is an
    error, not a silent screenshot.
    """
    try:
        from playwright.sync_api import Error as PlaywrightError
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise ViewerError("the browser check needs playwright: pip install 'lanebench[dev]'") from e
    exe = chromium or chromium_path()
    if exe is None:
        raise ViewerError("no Chromium found (apt-get install chromium, or set LANEBENCH_CHROMIUM)")
    deadline = time.monotonic() + timeout_s

    def left_ms() -> float:
        return max(1_000.0, (deadline - time.monotonic()) * 1e3)

    with ExitStack() as stack:
        urls = [stack.enter_context(serve(Path(r), timeout_s=min(30.0, timeout_s))) for r in rrds]
        # Playwright's screenshot first awaits document.fonts.ready, which the viewer's page can leave pending for
        # longer than the whole budget (a CI run timed out "waiting for fonts to load..." after the viewer had
        # settled); the polling below waits for a stable picture anyway. The driver reads this when it starts.
        with patch.dict(os.environ, {"PW_TEST_SCREENSHOT_NO_FONTS_READY": "1"}):
            pw = stack.enter_context(sync_playwright())
        browser = pw.chromium.launch(executable_path=str(exe), args=list(CHROMIUM_ARGS), timeout=left_ms())
        stack.callback(browser.close)
        context = browser.new_context(viewport={"width": size[0], "height": size[1]}, color_scheme="dark")
        pages = []
        for url in urls:
            page = context.new_page()
            try:
                page.goto(url, timeout=left_ms())
            except PlaywrightError as e:
                raise ViewerError(f"could not open the web viewer at {url}: {e}") from e
            pages.append(page)
        opened = time.monotonic()
        previous: list[np.ndarray | None] = [None] * len(pages)
        stable = [0] * len(pages)
        done: dict[int, Shot] = {}
        while len(done) < len(pages):
            if time.monotonic() > deadline:
                waiting = [i for i in range(len(pages)) if i not in done]
                names = ", ".join(str(rrds[i]) for i in waiting)
                raise ViewerError(f"the web viewer did not settle within {timeout_s:.0f} s for {names}", previous[waiting[0]])
            time.sleep(poll_s)
            for i, page in enumerate(pages):
                if i in done:
                    continue
                try:
                    img = _decode(page.screenshot(timeout=left_ms()))
                except PlaywrightError as e:
                    raise ViewerError(f"screenshot of the viewer showing {rrds[i]} failed: {e}") from e
                if _shown(page) and _same(img, previous[i], tolerance):
                    stable[i] += 1
                    if stable[i] >= stable_polls:
                        done[i] = Shot(Path(rrds[i]), img, time.monotonic() - opened)
                else:
                    stable[i] = 0
                previous[i] = img
        return [done[i] for i in range(len(pages))]


def _shown(page: Page) -> bool:
    """Whether the page shows the viewer's canvas (rerun's index.html reveals it once the app runs)."""
    script = "(() => { const c = document.getElementById('the_canvas_id'); return !c || c.classList.contains('visible'); })()"
    return bool(page.evaluate(script))


def _same(img: np.ndarray, prev: np.ndarray | None, tolerance: float) -> bool:
    """Whether two screenshots differ in at most ``tolerance`` of their pixels."""
    return prev is not None and img.shape == prev.shape and float(np.mean(np.any(img != prev, axis=2))) <= tolerance


# ----------------------------------------------------------------------------- reading the screenshot

TITLE_BAR_PX = 30  # a view's title bar (name, buttons) above its content
SEPARATOR_TOLERANCE_PX = 4  # a separator may sit this far from where the shares put it
SEPARATOR_COVERAGE = 0.8  # ... and must be drawn along this fraction of its length


@dataclass(frozen=True)
class Box:
    """A pixel rectangle [x0, x1) x [y0, y1)."""

    x0: int
    y0: int
    x1: int
    y1: int

    def crop(self, img: np.ndarray) -> np.ndarray:
        return img[self.y0 : self.y1, self.x0 : self.x1]

    def content(self) -> Box:
        """The view's drawing area: below the title bar, a few pixels in from the edges."""
        return Box(self.x0 + 4, min(self.y0 + TITLE_BAR_PX, self.y1), self.x1 - 4, self.y1 - 4)


def separator_color(img: np.ndarray) -> np.ndarray:
    """Colour of the one-pixel line under the viewer's top bar (the colour of every separator)."""
    h, w = img.shape[:2]
    for y in range(1, h // 8):
        row = img[y]
        if (
            np.mean(np.all(row == row[w // 2], axis=1)) > 0.95
            and np.any(row[w // 2] != img[y - 1, w // 2])
            and np.any(row[w // 2] != img[y + 1, w // 2])
        ):
            return row[w // 2].copy()
    raise ViewerError("no top-bar separator line found: this does not look like the Rerun viewer")


def viewport(img: np.ndarray, sep: np.ndarray) -> Box:
    """The area the blueprint's containers fill: between the top bar's line and the time panel's (or the bottom)."""
    full = np.nonzero(np.mean(np.all(img == sep, axis=2), axis=1) > 0.95)[0]
    top = int(full[0]) + 1
    below = full[full > top + img.shape[0] // 4]
    bottom = int(below[-1]) if len(below) else img.shape[0]
    return Box(0, top, img.shape[1], bottom)


def _has_separator(img: np.ndarray, sep: np.ndarray, box: Box, pos: int, vertical: bool) -> bool:
    """Whether a separator line is drawn near ``pos`` across ``box`` (a column if vertical, else a row)."""
    lo, hi = pos - SEPARATOR_TOLERANCE_PX, pos + SEPARATOR_TOLERANCE_PX + 1
    band = img[box.y0 : box.y1, lo:hi] if vertical else img[lo:hi, box.x0 : box.x1]
    hits = np.all(band == sep, axis=2)
    coverage = hits.mean(axis=0 if vertical else 1)
    return bool(coverage.max() >= SEPARATOR_COVERAGE)


def view_boxes(blueprint: object, img: np.ndarray) -> dict[str, Box]:
    """Screen box of every view the blueprint shows (the active tab of a Tabs), checked against the drawn separators."""
    sep = separator_color(img)
    root = getattr(blueprint, "root_container", blueprint)
    boxes: dict[str, Box] = {}

    def place(node: object, box: Box) -> None:
        kind = str(getattr(node, "kind", "")).lower()
        children = getattr(node, "contents", None)
        if "horizontal" in kind or "vertical" in kind:
            vertical = "horizontal" in kind  # children side by side: vertical separator lines
            shares = getattr(node, "column_shares" if vertical else "row_shares", None) or [1.0] * len(children)
            edges = np.concatenate([[0.0], np.cumsum(shares) / np.sum(shares)])
            lo, size = (box.x0, box.x1 - box.x0) if vertical else (box.y0, box.y1 - box.y0)
            cuts = [lo + round(e * size) for e in edges]
            for i, child in enumerate(children):
                if i > 0 and not _has_separator(img, sep, box, cuts[i], vertical):
                    raise ViewerError(f"no separator near {'x' if vertical else 'y'}={cuts[i]} where the blueprint splits {box}")
                a, b = cuts[i] + (1 if i > 0 else 0), cuts[i + 1]
                place(child, Box(a, box.y0, b, box.y1) if vertical else Box(box.x0, a, box.x1, b))
        elif "tabs" in kind:
            place(children[int(getattr(node, "active_tab", None) or 0)], box)
        else:
            boxes[str(node.name)] = box

    place(root, viewport(img, sep))
    return boxes


def content_fraction(img: np.ndarray, box: Box, threshold: int = 24) -> float:
    """Fraction of a view's drawing area that differs from its background (its most common colour)."""
    area = box.content().crop(img).reshape(-1, 3).astype(np.int16)
    if len(area) == 0:
        return 0.0
    packed = (area[:, 0].astype(np.int32) << 16) | (area[:, 1].astype(np.int32) << 8) | area[:, 2]
    colors, counts = np.unique(packed, return_counts=True)
    top = int(colors[np.argmax(counts)])
    background = np.array([top >> 16, (top >> 8) & 0xFF, top & 0xFF], dtype=np.int16)
    return float(np.mean(np.abs(area - background).max(axis=1) > threshold))
