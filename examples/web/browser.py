"""Serving the web example and driving headless Chromium, for tests/test_web.py and
screenshot.py: a static file server for this folder with a btfcl web export mounted at
``export/``, and a selenium session on the system's Chromium (Debian: chromium,
chromium-driver) rendering WebGL2 with SwiftShader."""

from __future__ import annotations

import functools
import http.server
import shutil
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

HERE = Path(__file__).resolve().parent
THREE = HERE / "node_modules" / "three" / "build" / "three.module.js"


class _Handler(http.server.SimpleHTTPRequestHandler):
    """This folder, with ``/export/`` answered from the export folder."""

    def __init__(self, *args, export: Path, **kwargs):
        self.export = export
        super().__init__(*args, directory=str(HERE), **kwargs)

    def translate_path(self, path: str) -> str:
        if path.startswith("/export/"):
            relative = Path(super().translate_path(path)).relative_to(HERE / "export")
            return str(self.export / relative)
        return super().translate_path(path)

    def log_message(self, *args) -> None:       # quiet
        pass


@contextmanager
def serve(export: Path, port: int = 0) -> Iterator[str]:
    """The URL of a local server of the example on ``port`` (0: any free one), with
    ``export`` at ``export/``."""
    handler = functools.partial(_Handler, export=Path(export).resolve())
    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def missing() -> str | None:
    """What the browser tests lack here, or None."""
    if not THREE.exists():
        return f"three.js is not installed ({THREE}): run `npm ci` in {HERE}"
    for program, package in (("chromium", "chromium"), ("chromedriver", "chromium-driver")):
        if shutil.which(program) is None:
            return f"{program} is not installed (Debian package {package})"
    try:
        import selenium  # noqa: F401
    except ModuleNotFoundError:
        return "selenium is not installed (pip install 'btfcl[test]')"
    return None


@contextmanager
def chromium(width: int = 1280, height: int = 720):
    """A headless Chromium session (selenium WebDriver) with WebGL2 on SwiftShader."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", f"--window-size={width},{height}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    try:
        yield driver
    finally:
        driver.quit()
