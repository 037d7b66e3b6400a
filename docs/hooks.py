"""mkdocs hooks: serve the result plots from benchmarks/results without copying them into docs/, and make the
CLI shim (docs/cli_click.py) importable for mkdocs-click.

A page refers to a plot by its real path relative to the page (`../../benchmarks/results/…/report.png`), so the same
Markdown shows the image on GitHub; the build adds each such PNG as a file at `benchmarks/results/…` in the site and
points the page's link there.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path
from typing import Any

import cli_click  # noqa: F401  (mkdocs puts this folder on sys.path only while it loads hooks; mkdocs-click imports it later)
from mkdocs.config.defaults import MkDocsConfig
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

IMAGE = re.compile(r"(!\[[^\]]*\]\()([^)\s]+\.png)(\))")
SERVED = "benchmarks/results"  # the only folder outside docs/ the site takes files from


def _repo(config: MkDocsConfig) -> Path:
    return Path(config.config_file_path).resolve().parent


def _plot(page_path: Path, ref: str, repo: Path) -> str | None:
    """The repo-relative path of a plot a page refers to, None when the reference is not into benchmarks/results."""
    target = (page_path.parent / ref).resolve()
    try:
        rel = target.relative_to(repo).as_posix()
    except ValueError:
        return None
    return rel if rel.startswith(SERVED + "/") else None


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add every plot a page refers to as a site file; a missing one stops the build naming the page."""
    repo = _repo(config)
    for page in list(files.documentation_pages()):
        path = Path(page.abs_src_path)
        for _, ref, _ in IMAGE.findall(path.read_text(encoding="utf-8")):
            rel = _plot(path, ref, repo)
            if rel is None or files.get_file_from_path(rel) is not None:
                continue
            if not (repo / rel).is_file():
                raise PluginError(f"{page.src_uri}: no plot at {rel}")
            files.append(File(rel, src_dir=str(repo), dest_dir=config.site_dir,
                              use_directory_urls=config.use_directory_urls))
    return files


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, **_: Any) -> str:
    """Point each plot reference at the file on_files added, relative to this page."""
    repo = _repo(config)
    path = Path(page.file.abs_src_path)
    here = posixpath.dirname(page.file.src_uri)

    def site_ref(match: re.Match[str]) -> str:
        rel = _plot(path, match[2], repo)
        return match[0] if rel is None else f"{match[1]}{posixpath.relpath(rel, here or '.')}{match[3]}"

    return IMAGE.sub(site_ref, markdown)
