"""Check the docs site and the service's /docs page in a real headless browser (Chromium).

    python tools/browser_check.py SITE_DIR [--out DIR]

Serves the built site (``mkdocs build -d SITE_DIR``) and starts ``evopt serve`` on free local
ports, then for each page has Chromium render it (JavaScript run), takes a screenshot and dumps
the rendered DOM. It checks what only a browser shows: the theme's script ran (the search box is
built), the inline figures decode, and Swagger UI built its operation list from the OpenAPI
schema; and the static site's rendering checks (tools/check_site.py: no Sphinx role or unresolved
cross-reference shown as text, no table column empty in every row) on the rendered DOM. Exit 1
naming the page and what is missing; exit 0 with "skipped" if no Chromium is
installed (the CI machine has only Python).
"""

from __future__ import annotations

import argparse
import functools
import http.server
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_site import render_defects  # noqa: E402  (the same checks on the DOM the browser built)

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--virtual-time-budget=8000"]


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args) -> None:  # the page list is the report
        pass


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser(args: list[str], profile: str) -> str:
    exe = next(b for b in map(shutil.which, BROWSERS) if b)
    run = subprocess.run([exe, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True, text=True,
                         timeout=120)
    return run.stdout


def _wait(url: str, seconds: float = 30.0) -> None:
    end = time.time() + seconds
    while time.time() < end:
        try:
            urllib.request.urlopen(url, timeout=2).read()
            return
        except OSError:
            time.sleep(0.3)
    raise SystemExit(f"browser check: {url} did not answer in {seconds:.0f} s")


def _blank(png: Path) -> bool:
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    return float(img[..., :3].std()) < 0.02


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", type=Path, help="the built docs site (mkdocs build -d SITE)")
    parser.add_argument("--out", type=Path, default=None, help="where to keep the screenshots (default: a temp dir)")
    opts = parser.parse_args(argv)
    if not any(map(shutil.which, BROWSERS)):
        print("browser check skipped: no Chromium on this machine")
        return 0
    out = opts.out or Path(tempfile.mkdtemp(prefix="evopt-browser-"))
    out.mkdir(parents=True, exist_ok=True)
    site_port, api_port = _free_port(), _free_port()
    handler = functools.partial(_QuietHandler, directory=str(opts.site))
    http.server.ThreadingHTTPServer.allow_reuse_address = True
    server = http.server.ThreadingHTTPServer(("127.0.0.1", site_port), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    api = subprocess.Popen([sys.executable, "-m", "evopt", "serve", "--host", "127.0.0.1", "--port", str(api_port), "--state", ":memory:"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    failures: list[str] = []
    try:
        _wait(f"http://127.0.0.1:{site_port}/")
        _wait(f"http://127.0.0.1:{api_port}/health")
        pages = {
            # name: (url, strings the rendered DOM must hold)
            "site-home": (f"http://127.0.0.1:{site_port}/", ['class="md-search__input"', "evopt documentation"]),
            "site-quickstart": (f"http://127.0.0.1:{site_port}/quickstart/",
                                ["data:image/png;base64", "ScheduleResult(", "md-nav"]),
            "site-policies": (f"http://127.0.0.1:{site_port}/policies/", ["data:image/png;base64", "of offline"]),
            "site-sessions": (f"http://127.0.0.1:{site_port}/sessions/",
                              ["user history / stated inputs", "interval-mpc", "tie-break 1e-05"]),
            "site-api": (f"http://127.0.0.1:{site_port}/api/", ["schedule_day", "Parameters", "doc-section"]),
            "service-docs": (f"http://127.0.0.1:{api_port}/docs",
                             ["swagger-ui", "opblock", "/schedule", "/window", "/queue", "/predict", "/simulate",
                              "/health"]),
        }
        with tempfile.TemporaryDirectory() as profile:
            for name, (url, wanted) in pages.items():
                height = 4200 if name == "site-policies" else 1600  # the policies page's figure is low
                png = out / f"{name}.png"
                _browser([f"--screenshot={png}", f"--window-size=1280,{height}", url], profile)
                dom = _browser(["--dump-dom", url], profile)
                missing = [w for w in wanted if w not in dom]
                if name.startswith("site-"):
                    failures.extend(render_defects(f"{name}: {url}", dom))
                if not png.exists() or _blank(png):
                    failures.append(f"{name}: {url}: the screenshot is missing or blank")
                if missing:
                    failures.append(f"{name}: {url}: the rendered page lacks {missing}")
                print(f"{name:16s} {url:45s} DOM {len(dom):8d} chars  screenshot {png}")
    finally:
        api.terminate()
        api.wait(timeout=10)
        server.shutdown()
    for line in failures:
        print(line, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
