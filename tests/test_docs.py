"""The documentation site: `mkdocs build --strict` passes, and in a real headless Chromium every page loads, no
internal link answers 404 or names a missing anchor, and every image loads.

The browser is Debian's Chromium (`apt-get install chromium`), driven by playwright without its own browser download.
Without /usr/bin/chromium the browser test is skipped, unless DCWM_REQUIRE_BROWSER=1 (CI) makes that a failure.
DCWM_DOCS_SCREENSHOT=PATH also writes the home page's screenshot there.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.error import HTTPError
from urllib.parse import urldefrag, urlsplit
from urllib.request import urlopen

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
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


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site as `mkdocs build --strict` writes it (a warning, e.g. a broken link or anchor, fails the build)."""
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stdout}\n{done.stderr}"
    return out


def test_docs_build_strictly_with_the_cli_reference_and_the_plots(site: Path) -> None:
    cli = (site / "reference/cli/index.html").read_text(encoding="utf-8")
    for command in ("collect", "pretrain", "finetune", "evaluate", "doctor", "sweep"):
        assert f"dcwm {command} [OPTIONS]" in cli, f"the CLI reference lacks dcwm {command}"
    assert "--episodes" in cli and "\\[" not in cli  # options are listed, rich's escapes are gone
    api = (site / "reference/python-api/index.html").read_text(encoding="utf-8")
    for name in ("DCWMAgent", "load_agent", "open_dataset", "load_datasets", "run_sweep", "make_env"):
        assert name in api, f"the Python API page lacks {name}"
    settings = (site / "reference/settings/index.html").read_text(encoding="utf-8")
    import dataclasses

    from dcwm_pipeline.agent.config import AgentConfig
    from dcwm_pipeline.agent.planners.mppi import MPPIConfig

    for cls in (AgentConfig, MPPIConfig):  # every key a user may --set or --plan, read from the classes
        for f in dataclasses.fields(cls):
            if f.name not in ("planner", "name"):
                assert f"<code>{f.name}</code>" in settings, f"the settings reference lacks {f.name}"
    plots = list((site / "benchmarks/results").rglob("*.png"))
    assert plots, "no result plot was added to the site"
    assert not list(site.rglob("*.py")), "docs/*.py (the build's hooks) must not be published"


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002  (the base class's name)
        pass


@pytest.fixture(scope="module")
def served(site: Path) -> Iterator[str]:
    """The built site on a localhost port, as a browser would fetch it."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(site)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def _pages(site: Path) -> list[str]:
    """Every page the build wrote, as its URL path ('' is the home page)."""
    paths = [p.relative_to(site).as_posix() for p in site.rglob("index.html")]
    return sorted(p.removesuffix("index.html") for p in paths)


def _status(url: str) -> int:
    try:
        with urlopen(url, timeout=10) as answer:
            return answer.status
    except HTTPError as error:
        return error.code


def _ids(site: Path, path: str) -> set[str]:
    """The element ids of a built page, for the anchors links point at."""
    file = site / path / "index.html" if path.endswith("/") or not path else site / path
    if not file.is_file():
        return set()
    return set(re.findall(r'\bid="([^"]+)"', file.read_text(encoding="utf-8")))


def _browser():
    """playwright's sync API, or a skip (a failure under DCWM_REQUIRE_BROWSER=1) naming what is missing."""
    missing = None
    if not CHROMIUM.is_file():
        missing = f"{CHROMIUM} is not installed (apt-get install chromium)"
    else:
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            missing = "the playwright package is not installed (pip install -e '.[dev]')"
    if missing is None:
        return sync_playwright
    if os.environ.get("DCWM_REQUIRE_BROWSER") == "1":
        pytest.fail(f"DCWM_REQUIRE_BROWSER=1 but {missing}")
    pytest.skip(missing)


def test_every_page_loads_in_chromium_with_no_broken_link_or_image(site: Path, served: str, tmp_path: Path) -> None:
    sync_playwright = _browser()
    pages = _pages(site)
    origin = urlsplit(served).netloc
    links: dict[str, str] = {}  # target URL -> a page that links to it
    failed: list[str] = []  # same-origin requests that failed or answered >= 400, with the page

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            # nothing leaves localhost (material asks api.github.com for the repository's facts)
            page.route(
                "**/*",
                lambda route: route.continue_() if urlsplit(route.request.url).netloc == origin else route.abort(),
            )
            page.on("response", lambda r: failed.append(f"{r.status} {r.url}") if r.status >= 400 else None)
            page.on(
                "requestfailed",
                lambda r: failed.append(f"failed {r.url}") if urlsplit(r.url).netloc == origin else None,
            )

            nav: set[str] = set()
            for path in pages:
                url = served + path
                answer = page.goto(url, wait_until="load")
                assert answer is not None and answer.status == 200, f"{url}: {answer and answer.status}"
                assert page.locator("article h1").count() >= 1, f"{url} has no title"
                if path == "":
                    shot = tmp_path / "home.png"
                    page.screenshot(path=str(shot), full_page=True)
                    if os.environ.get("DCWM_DOCS_SCREENSHOT"):
                        page.screenshot(path=os.environ["DCWM_DOCS_SCREENSHOT"], full_page=True)
                    nav = {
                        urlsplit(h).path
                        for h in page.eval_on_selector_all(
                            "nav.md-nav--primary a.md-nav__link[href]", "els => els.map(e => e.href)"
                        )
                    }
                for href in page.eval_on_selector_all("a[href]", "els => els.map(e => e.href)"):
                    if urlsplit(href).netloc == origin:
                        links.setdefault(href, url)
                images = page.eval_on_selector_all(
                    "img", "els => els.map(e => [e.currentSrc || e.src, e.complete && e.naturalWidth > 0])"
                )
                broken = [src for src, loaded in images if not loaded]
                assert not broken, f"{url}: images that did not load: {broken}"
        finally:
            browser.close()

    assert not failed, f"same-origin requests that failed: {failed}"
    unlisted = {"/" + p for p in pages} - nav - {"/"}
    assert not unlisted, f"pages missing from the navigation: {sorted(unlisted)}"
    for href, source in sorted(links.items()):
        target, fragment = urldefrag(href)
        assert _status(target) == 200, f"{source} links to {href}, which answers {_status(target)}"
        if fragment:
            assert fragment in _ids(site, urlsplit(target).path.lstrip("/")), (
                f"{source} links to {href}, and that page has no #{fragment}"
            )
