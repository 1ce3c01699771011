"""Serve the three.js example with a btfcl web export: ``python examples/web/serve.py EXPORT``
(after ``npm ci`` in examples/web), then open the printed address."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from browser import THREE, serve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export", type=Path, help="folder written by `btfcl web`")
    parser.add_argument("--port", type=int, default=8000, help="port (0: any free one)")
    args = parser.parse_args()
    if not (args.export / "materials.json").exists():
        parser.error(f"{args.export} holds no materials.json: write it with `btfcl web`")
    if not THREE.exists():
        parser.error(f"three.js is missing: run `npm ci` in {THREE.parents[2]}")
    try:
        with serve(args.export, args.port) as url:
            print(f"serving {args.export} at {url}/index.html (Ctrl-C stops)")
            while True:
                time.sleep(3600)
    except KeyboardInterrupt:
        pass
    except OSError as error:
        parser.error(f"cannot serve on port {args.port} ({error.strerror}); choose another "
                     "with --port")

if __name__ == "__main__":
    main()
