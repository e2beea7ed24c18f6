"""Screenshots of every dashboard page from a running gateway (e.g. `make demo`).

    .venv/bin/python docs/dashboard/screenshots.py http://127.0.0.1:8000 [OUT_DIR]

Drives Debian's chromium through Playwright at 1366×768 (the laptop size the pages are laid
out for); the decision page shows the newest camera-confirmed decision (else the newest
with a pallet).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def newest_with_pallet(url: str) -> str | None:
    items = httpx.get(f"{url}/api/v1/decisions?limit=200", timeout=10).json()["items"]
    for flag in ("confirmed", "pallet"):
        for d in items:
            if d["flags"][flag]:
                return d["id"]
    return items[0]["id"] if items else None


def main(url: str, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    pages = {"overview": "/?window=1h", "live": "/live", "map": "/map",
             "qualification": "/qualification"}
    did = newest_with_pallet(url)
    if did:
        pages["decision"] = f"/decisions/{did}"
    with sync_playwright() as p, tempfile.TemporaryDirectory() as prof:
        ctx = p.chromium.launch_persistent_context(
            prof, executable_path="/usr/bin/chromium", args=ARGS, headless=True,
            viewport={"width": 1366, "height": 768})
        page = ctx.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        for name, path in pages.items():
            page.goto(url + path)
            page.wait_for_selector("body[data-loaded='1']", timeout=90_000)
            page.wait_for_timeout(1500)
            full = name not in ("live", "qualification")
            page.screenshot(path=str(out / f"{name}.png"), full_page=full)
            print(out / f"{name}.png")
        wall = ctx.new_page()  # the same overview on a 1080p wall display
        wall.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        wall.set_viewport_size({"width": 1920, "height": 1080})
        wall.goto(url + pages["overview"])
        wall.wait_for_selector("body[data-loaded='1']", timeout=90_000)
        wall.wait_for_timeout(1500)
        wall.screenshot(path=str(out / "overview-wall.png"))
        print(out / "overview-wall.png")
        ctx.close()
    if errors:
        raise SystemExit(f"browser console errors: {errors}")


if __name__ == "__main__":
    main(sys.argv[1].rstrip("/"), Path(sys.argv[2] if len(sys.argv) > 2 else "docs/dashboard"))
