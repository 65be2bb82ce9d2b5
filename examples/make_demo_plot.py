"""Regenerates the README's plot, docs/demo_path0.png, from today's code: runs `jtotp demo --out DIR` (which writes
DIR/demo_result.npz and a plot per path) in a temporary folder and copies path 0's plot.

    python examples/make_demo_plot.py          # about a minute on a laptop CPU
"""

import pathlib
import shutil
import sys
import tempfile

from jtotp.cli import main

if __name__ == "__main__":
    target = pathlib.Path(__file__).resolve().parent.parent / "docs" / "demo_path0.png"
    with tempfile.TemporaryDirectory() as tmp:
        rc = main(["demo", "--out", tmp])
        if rc != 0:
            sys.exit(f"jtotp demo exited with {rc}; docs/demo_path0.png left as it was")
        shutil.copyfile(pathlib.Path(tmp) / "demo_path0.png", target)
    print(f"written: {target}")
