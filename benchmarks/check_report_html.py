"""Open a self-contained HTML report in a real headless browser and check it.

This is the check behind "report.html shows every figure with no network request".
It loads REPORT.html from its file:// URL in headless Chromium and checks that

* no request leaves the file: every request is the file:// URL of the report itself, a
  ``data:`` URI (or a ``blob:`` made from one in the page); anything else -- http(s), ws,
  another local file -- is an offending request; network requests are aborted by a route
  (so the check never waits on the network) and still counted;
* every ``<img>`` loaded (``complete`` and ``naturalWidth > 0``);
* no page error (uncaught exception) and no console error.

It prints a short summary (images, how many loaded, their encoded / decoded sizes, every
offending request or image, the errors) and exits 0 when all holds, 1 when something does
not, 2 for a usage error (report missing, Playwright or the browser missing).

    python3 benchmarks/check_report_html.py REPORT.html [--screenshot FILE.png]
        [--browser /usr/bin/chromium] [--timeout 30]

Needs ``pip install playwright`` and Debian's ``chromium`` (``apt-get install chromium``,
which gives /usr/bin/chromium), or ``--browser PATH`` to any Chromium; never
``playwright install`` (it downloads browsers).  Not part of the package and not one of
its dependencies: nothing in ``mponav`` imports it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import unquote, urldefrag

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

# In the page: every image, with the length of its src (data URIs are kept whole here only
# to be measured; the short src is what gets printed).
IMAGES_JS = """() => Array.from(document.images).map(i => ({
    src: i.src.slice(0, 80), len: i.src.length,
    b64: i.src.startsWith('data:') && /;base64,/.test(i.src.slice(0, 200)),
    body: i.src.startsWith('data:') ? i.src.length - i.src.indexOf(',') - 1 : 0,
    complete: i.complete, w: i.naturalWidth, h: i.naturalHeight}))"""


def _fail_usage(msg: str) -> int:
    print(f"check_report_html: error: {msg}", file=sys.stderr)
    return 2


def _same_file(url: str, self_url: str) -> bool:
    a, b = urldefrag(url)[0], urldefrag(self_url)[0]
    return a == b or unquote(a) == unquote(b)


def _allowed(url: str, self_url: str) -> bool:
    return url.startswith(("data:", "blob:")) or _same_file(url, self_url)


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB"):
        if n < 1024 or unit == "MiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", metavar="REPORT.html")
    ap.add_argument("--screenshot", metavar="FILE.png", help="write a full-page screenshot")
    ap.add_argument("--browser", default="/usr/bin/chromium", metavar="PATH",
                    help="Chromium executable (default /usr/bin/chromium)")
    ap.add_argument("--timeout", type=float, default=30.0, metavar="S",
                    help="seconds allowed for the page to load (default 30)")
    args = ap.parse_args(argv)

    report = Path(args.report)
    if not report.is_file():
        return _fail_usage(f"{args.report}: no such file")
    if args.timeout <= 0:
        return _fail_usage("--timeout must be > 0")
    browser_path = shutil.which(args.browser) or args.browser
    if not (os.path.isfile(browser_path) and os.access(browser_path, os.X_OK)):
        return _fail_usage(f"browser {args.browser} not found: apt-get install chromium, "
                           "or pass --browser PATH to a Chromium")
    try:
        from playwright.sync_api import Error as PWError
        from playwright.sync_api import TimeoutError as PWTimeout
        from playwright.sync_api import sync_playwright
    except ImportError:
        return _fail_usage("Python Playwright is missing: pip install playwright "
                           "(no 'playwright install' needed; the browser is --browser)")

    self_url = report.resolve().as_uri()
    requests: list[str] = []
    offending: list[str] = []
    page_errors: list[str] = []
    console_errors: list[str] = []
    problems: list[str] = []
    t0 = time.monotonic()

    def on_request(req) -> None:
        url = req.url
        requests.append(url)
        if not _allowed(url, self_url) and url not in offending:
            offending.append(url)

    def on_route(route) -> None:
        url = route.request.url
        if url.startswith("file:") or _allowed(url, self_url):
            route.continue_()       # another local file is counted by on_request, not hidden
        else:
            route.abort("blockedbyclient")

    with tempfile.TemporaryDirectory(prefix="check_report_html_") as tmp:
        try:
            with sync_playwright() as pw:
                try:
                    browser = pw.chromium.launch(
                        executable_path=browser_path, headless=True, args=CHROMIUM_ARGS,
                        timeout=args.timeout * 1000, env={**os.environ, "HOME": tmp})
                except PWError as e:
                    return _fail_usage(f"cannot start {browser_path}: "
                                       f"{str(e).strip().splitlines()[0]}")
                version = browser.version
                try:
                    ctx = browser.new_context(service_workers="block")
                    page = ctx.new_page()
                    page.on("request", on_request)
                    page.on("pageerror", lambda exc: page_errors.append(str(exc).strip()))
                    page.on("console", lambda m: console_errors.append(m.text.strip())
                            if m.type == "error" else None)
                    page.route("**/*", on_route)
                    try:
                        page.goto(self_url, wait_until="load", timeout=args.timeout * 1000)
                    except PWTimeout:
                        problems.append(f"page did not reach 'load' in {args.timeout:g} s")
                    images = page.evaluate(IMAGES_JS)
                    if args.screenshot:
                        try:
                            page.screenshot(path=args.screenshot, full_page=True,
                                            timeout=args.timeout * 1000)
                        except PWError as e:
                            problems.append(f"screenshot failed: "
                                            f"{str(e).strip().splitlines()[0]}")
                finally:
                    browser.close()
        except PWError as e:
            print(f"check_report_html: browser failure: {str(e).strip().splitlines()[0]}",
                  file=sys.stderr)
            return 1
    elapsed = time.monotonic() - t0

    loaded = [im for im in images if im["complete"] and im["w"] > 0]
    bad_images = [im for im in images if not (im["complete"] and im["w"] > 0)]
    encoded = sum((im["body"] * 3 // 4) if im["b64"] else (im["body"] or 0) for im in images)
    decoded = sum(im["w"] * im["h"] * 4 for im in loaded)
    n_pixels = sum(im["w"] * im["h"] for im in loaded)

    print(f"report: {report}  ({_fmt_bytes(report.stat().st_size)}; {version}; "
          f"{elapsed:.2f} s)")
    print(f"images: {len(images)}, loaded {len(loaded)}; inline data {_fmt_bytes(encoded)}, "
          f"decoded {n_pixels} px = {_fmt_bytes(decoded)} RGBA")
    print(f"requests: {len(requests)}, offending {len(offending)}")
    for url in offending:
        print(f"  offending request: {url[:160]}")
    for im in bad_images:
        print(f"  image not loaded: {im['src']}  (complete={im['complete']}, "
              f"{im['w']}x{im['h']})")
    for msg in page_errors:
        print(f"  page error: {msg.splitlines()[0][:200] if msg else '(empty)'}")
    for msg in console_errors:
        print(f"  console error: {msg.splitlines()[0][:200] if msg else '(empty)'}")
    for msg in problems:
        print(f"  problem: {msg}")
    if args.screenshot and not any(p.startswith("screenshot") for p in problems):
        print(f"screenshot: {args.screenshot}")
    ok = not (offending or bad_images or page_errors or console_errors or problems)
    print("OK: self-contained, every image shown, no error" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
