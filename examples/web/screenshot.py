"""A screenshot of the three.js example in headless Chromium:
``python examples/web/screenshot.py EXPORT OUTPUT.png``. The README's picture:
``make demo``, then ``make web-screenshot``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from browser import chromium, missing, serve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export", type=Path, help="folder written by `btfcl web`")
    parser.add_argument("output", type=Path, help="PNG file to write")
    parser.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT of the window")
    parser.add_argument("--materials", default="",
                        help="materials of the sphere, cloth and tile, comma-separated")
    args = parser.parse_args()
    reason = missing()
    if reason:
        parser.error(reason)
    width, height = (int(n) for n in args.size.split("x"))
    with serve(args.export) as url, chromium(width, height) as driver:
        chosen = f"&materials={args.materials}" if args.materials else ""
        driver.get(f"{url}/index.html?export=export/&still=1{chosen}")
        deadline = time.monotonic() + 120
        while not driver.execute_script("return document.body.dataset.ready ||"
                                        " document.body.dataset.error;"):
            if time.monotonic() > deadline:
                raise SystemExit("the page did not load its materials within 120 s")
            time.sleep(0.2)
        error = driver.execute_script("return document.body.dataset.error;")
        if error:
            raise SystemExit(f"the page could not load the export: {error}")
        time.sleep(2.0)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(args.output))
    print(f"{args.output}: {width} x {height} screenshot of {args.export}")


if __name__ == "__main__":
    main()
