"""Take the README's screenshot of the web view: ``formation demo`` flying, headless Chromium.

    python scripts/web_screenshot.py [--out docs/figures/web_view.png] [--after 45]

Starts ``formation demo --view-port 0`` (lab, esp32 links), waits until the fleet has flown
``--after`` seconds in formation, closes the software-rendering notice and saves a PNG.
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "web_view.png")
    parser.add_argument("--after", type=float, default=45.0, help="seconds after the start")
    args = parser.parse_args()
    from browser_harness import chromium_page

    demo = subprocess.Popen(
        [sys.executable, "-m", "formation_cli.main", "demo", "--view-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url: list[str] = []
    started = threading.Event()

    def read() -> None:
        for line in demo.stdout:
            print(line.rstrip(), flush=True)
            m = re.search(r"web view: (http://\S+)", line)
            if m:
                url.append(m.group(1))
            if line.startswith("start:"):
                started.set()
        started.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        if not started.wait(180) or not url:
            raise RuntimeError("the demo did not start")
        with chromium_page({"width": 1600, "height": 900}) as (page, console):
            page.goto(url[0])
            page.locator(".vehicle-row").nth(4).wait_for(timeout=60_000)
            page.wait_for_function(
                f"() => Number(document.querySelector('.gcs-status').dataset.t) > {args.after}",
                timeout=int((args.after + 60) * 1000),
                polling=500,
            )
            close = page.locator("button.mantine-Notification-closeButton")
            for k in range(close.count()):
                close.nth(k).click()
            page.get_by_text("Fleet", exact=True).scroll_into_view_if_needed()
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            print(f"saved {args.out}; console errors: {console.errors}")
    finally:
        demo.send_signal(signal.SIGINT)
        demo.wait(60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
