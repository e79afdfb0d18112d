"""Render the README's pictures of rerun recordings with the real rerun viewer.

Runs ``two_mass_heuristic``, ``robot_joints_heuristic``, a constrained run (``gantry_constrained``:
its 3-D path and its input against the 5 V bound), a system of two FMUs (``lti_prefiltered_system``:
its block diagram, the connection the ILC signal is added onto in orange) and the
``butcher_table1`` sweep (at 20 runs per point, so it takes seconds), opens each recording in the
rerun viewer under a private Xvfb display and saves a screenshot into ``docs/images/``::

    apt-get install -y xvfb mesa-vulkan-drivers
    .venv/bin/python scripts/screenshots.py
    .venv/bin/python scripts/screenshots.py --only gantry_constrained lti_prefiltered_system    # some of them

The viewer draws with Vulkan (llvmpipe on a machine without a GPU); Xvfb runs with its Composite
extension off, since with it on the viewer's window stays black.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT / "docs" / "images"
#: the recipes whose run recordings are pictured, each as docs/images/<recipe>.png
RUNS = ("two_mass_heuristic", "robot_joints_heuristic", "gantry_constrained", "lti_prefiltered_system")
SWEEP = "butcher_table1_sweep"


def _free_display() -> int:
    for number in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            return number
    raise SystemExit("no free X display number between :90 and :139")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(rrd: Path, png: Path, size: str) -> None:
    """Open ``rrd`` in the rerun viewer on a fresh Xvfb display and save what it shows to ``png``."""
    display = _free_display()
    xvfb = subprocess.Popen(["Xvfb", f":{display}", "-screen", "0", "1920x1080x24", "-extension", "Composite"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        # RUST_LOG=error: no warning toasts (a Docker container, a software rasterizer) over the picture
        viewer = Path(sys.executable).parent / "rerun"
        subprocess.run([str(viewer), str(rrd), "--screenshot-to", str(png), "--window-size", size,
                        "--port", str(_free_port())], env={**os.environ, "DISPLAY": f":{display}", "RUST_LOG": "error"},
                       check=True, capture_output=True, timeout=300)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)
    print(f"{png.relative_to(ROOT) if png.is_relative_to(ROOT) else png}")


def cosim(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "cosim", *args], check=True, cwd=ROOT)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1600x1000", help="viewer window size (default 1600x1000)")
    parser.add_argument("--out", type=Path, default=IMAGES, help="folder for the PNGs (default docs/images)")
    parser.add_argument("--only", nargs="+", metavar="NAME", choices=[*RUNS, SWEEP],
                        help=f"render only these (of {', '.join([*RUNS, SWEEP])})")
    args = parser.parse_args()
    wanted = set(args.only or [*RUNS, SWEEP])
    if shutil.which("Xvfb") is None:
        raise SystemExit("Xvfb is missing: apt-get install -y xvfb mesa-vulkan-drivers")
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cosim-shots-") as tmp:
        tmp = Path(tmp)
        for recipe in RUNS:
            if recipe not in wanted:
                continue
            cosim("run", str(ROOT / "recipes" / f"{recipe}.toml"), "--output", str(tmp / recipe), "-q")
            screenshot(tmp / recipe / "run.rrd", args.out / f"{recipe}.png", args.size)
        if SWEEP in wanted:
            cosim("sweep", str(ROOT / "recipes" / "butcher_table1.toml"), "--runs", "20", "--workers", "2",
                  "--output", str(tmp / "sweep"))
            screenshot(tmp / "sweep" / "sweep.rrd", args.out / f"{SWEEP}.png", args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
