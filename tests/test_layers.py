"""The layout is the architecture: no module imports from a higher layer, and no two modules import each other,
at module level or inside a function (scripts/import_layers.py; its report: `python scripts/import_layers.py`)."""

import importlib.util
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def layers():
    spec = importlib.util.spec_from_file_location("import_layers", ROOT / "scripts" / "import_layers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_module_imports_upward_or_in_a_circle(layers):
    upward, circles, graph = layers.check()
    assert len(graph) > 60  # every module was read (dcwm_pipeline/ and cli/)
    assert upward == []
    assert circles == []


def test_the_walk_sees_an_upward_import_inside_a_function_and_cycles_deferred_or_not(layers, tmp_path, monkeypatch):
    """The checker itself: a lazy upward import, a module-level cycle and a cycle made by a deferred import are
    reported, all three."""
    for path, text in {
        "dcwm_pipeline/__init__.py": "",
        "dcwm_pipeline/envs/__init__.py": "def f():\n    from dcwm_pipeline.agent import x\n",
        "dcwm_pipeline/agent/__init__.py": "from dcwm_pipeline.agent import b\nx = 1\n",
        "dcwm_pipeline/agent/b.py": "from dcwm_pipeline.agent import c\n",
        "dcwm_pipeline/agent/c.py": "import dcwm_pipeline.agent.b\nfrom typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from dcwm_pipeline.sweep import y\n",
        "dcwm_pipeline/sweep/__init__.py": "y = 1\n",
        "dcwm_pipeline/data/d.py": "from dcwm_pipeline.data.e import z\n",
        "dcwm_pipeline/data/e.py": "def z():\n    from dcwm_pipeline.data import d\n",
        "cli/app.py": "from dcwm_pipeline.sweep import y\n",
    }.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(textwrap.dedent(text))
    monkeypatch.setattr(layers, "ROOT", tmp_path)
    upward, circles, _ = layers.check()
    # not the TYPE_CHECKING one
    assert [line.split(": ", 1)[1] for line in upward] == [
        "dcwm_pipeline.envs (layer 1) imports dcwm_pipeline.agent (layer 5)"
    ]
    assert circles == [
        ["dcwm_pipeline.agent.b", "dcwm_pipeline.agent.c"],
        ["dcwm_pipeline.data.d", "dcwm_pipeline.data.e"],
    ]
