"""mkdocs hooks: serve the result plots from benchmarks/results without copying them into docs/, make the CLI
shim (docs/cli_click.py) importable for mkdocs-click, and write the settings reference from the settings classes.

A page refers to a plot by its real path relative to the page (`../../benchmarks/results/…/report.png`), so the same
Markdown shows the image on GitHub; the build adds each such PNG as a file at `benchmarks/results/…` in the site and
points the page's link there.
"""

from __future__ import annotations

import dataclasses
import importlib
import posixpath
import re
from pathlib import Path
from typing import Any

# mkdocs puts this folder on sys.path only while it loads hooks; mkdocs-click imports cli_click later
import cli_click  # noqa: F401
from mkdocs.config.defaults import MkDocsConfig
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

IMAGE = re.compile(r"(!\[[^\]]*\]\()([^)\s]+\.png)(\))")
PIPE = "\\|"  # a | inside a Markdown table cell
SETTINGS = re.compile(r"<!-- settings: ([\w.]+) -->")  # a table of that class's documented fields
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
            files.append(
                File(rel, src_dir=str(repo), dest_dir=config.site_dir, use_directory_urls=config.use_directory_urls)
            )
    return files


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, **_: Any) -> str:
    """Point each plot reference at the file on_files added, relative to this page."""
    repo = _repo(config)
    path = Path(page.file.abs_src_path)
    here = posixpath.dirname(page.file.src_uri)

    def site_ref(match: re.Match[str]) -> str:
        rel = _plot(path, match[2], repo)
        return match[0] if rel is None else f"{match[1]}{posixpath.relpath(rel, here or '.')}{match[3]}"

    return SETTINGS.sub(lambda m: settings_table(m[1]), IMAGE.sub(site_ref, markdown))


def _shown(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return "[" + ", ".join(map(str, value)) + "]"
    return str(value)


def _values(f: dataclasses.Field) -> str:
    """The values a field may take, from its metadata (`setting`'s range or choices)."""
    if "choices" in f.metadata:
        return f" {PIPE} ".join(f"`{c}`" for c in f.metadata["choices"])
    if "range" in f.metadata:
        low, high, low_open = f.metadata["range"]
        return f"{'>' if low_open else '≥'} {low:g}" + (f", ≤ {high:g}" if high < 10**9 else "")
    return ""


def settings_table(path: str) -> str:
    """A Markdown table of the class at `path` (module.Class): each field with help, its default and values."""
    module, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    rows = ["| key | default | values | what it does |", "|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        flag = f.metadata.get("flag")
        if flag is None or not dataclasses.is_dataclass(cls) or f.name == "planner":
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        text = flag.help.replace("|", PIPE)
        rows.append(f"| `{f.name}` | `{_shown(default)}` | {_values(f)} | {text} |")
    if len(rows) == 2:
        raise PluginError(f"settings table: {path} has no documented field")
    return "\n".join(rows)
