"""3-D view frame time: snapshot update (shapes, clearance, vertex arrays) and a full render read
back, under Xvfb + Mesa llvmpipe (software GL: an upper bound of a real GPU's cost).

The update alone is printed beside the whole frame, so the GL share is their difference.
Run: ``.venv/bin/python benchmarks/bench_view3d.py`` (starts xvfb-run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    with tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, QT_QPA_PLATFORM="xcb")
        run = subprocess.run(
            ["xvfb-run", "-a", "-s", "-screen 0 1280x1024x24", sys.executable,
             str(ROOT / "tests" / "gl_render.py"), out, "turbine"],
            env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        if run.returncode != 0:
            print(run.stderr[-2000:])
            return 1
        probe = json.loads((Path(out) / "probe.json").read_text())
    print(f"load (1 min) {os.getloadavg()[0]:.2f}; renderer {probe['renderer']}, 640x480")
    print(f"update (shapes + clearance + vertex arrays): {probe['update_ms']:.1f} ms")
    print(f"update + render + read back, median of 20: {probe['frame_ms_median']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
