"""Screenshots of the demo's pages for the README (docs/*.png).

    python scripts/screenshots.py

Runs the demo into a temporary folder and photographs its correspondence and
animation pages, and the marker picker on the demo's models and markers, in headless
Chromium (needs the ``test`` extra and Debian's chromium).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from browser_util import missing_reason, screenshot  # noqa: E402


def main() -> int:
    reason = missing_reason()
    if reason:
        print(f"screenshots: {reason}", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "deftransfer", "demo", "--out", tmp, "-q"],
                       check=True, stdout=subprocess.DEVNULL)
        for page in ("correspondence", "animation"):
            out = ROOT / "docs" / f"{page}.png"
            screenshot(Path(tmp) / f"{page}.html", out, width=900, height=520)
            print(out)
        demo = ROOT / "deftransfer" / "demo"
        subprocess.run([sys.executable, "-m", "deftransfer", "markers", str(demo / "source.obj"),
                        str(demo / "target.obj"), "--markers", str(demo / "markers.yml"),
                        "--out", tmp, "-q"], check=True, stdout=subprocess.DEVNULL)
        out = ROOT / "docs" / "markers.png"
        screenshot(Path(tmp) / "markers.html", out, width=1100, height=600)
        print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
