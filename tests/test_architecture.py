"""The engine's shape: one method registry that everything reads, and imports that only go down the layers."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from bots_engine.baselines.rl_study import AGENTS
from bots_engine.cli import build_parser
from bots_engine.config import ConfigError, StudyConfig
from bots_engine.methods import METHOD_NAMES, METHODS, get_method, method_names
from bots_engine.optimisation.strategy import BOStrategy, get_strategy

ROOT = Path(__file__).resolve().parent.parent
ENGINE = ROOT / "bots_engine"

# lowest first; a module may import its own package and the packages of lower layers only
LAYERS: list[set[str]] = [
    {"methods", "numerics", "provenance", "features", "common"},
    {"config"},
    {"environment", "policy"},
    {"optimisation"},
    {"study"},
    {"baselines", "storage"},
    {"simulation", "calibration"},
    {"export"},
    {"sweeps"},
    {"fit_cli"},
    {"cli"},
]
LAYER_OF = {pkg: k for k, layer in enumerate(LAYERS) for pkg in layer}


# ----------------------------------------------------------------------------- the registry
def test_registry_covers_every_method_the_config_accepts():
    assert len(set(METHOD_NAMES)) == len(METHODS) >= 10
    for spec in METHODS:
        assert StudyConfig().with_overrides(optimiser={"method": spec.name}).optimiser.method == spec.name
        assert spec.label and spec.help and len(spec.help) > 20, spec
        assert spec.family in ("sobol", "bots", "ts", "rl")
        assert get_method(spec.name) is spec
    with pytest.raises(ConfigError) as err:
        StudyConfig().with_overrides(optimiser={"method": "turbo-magic"})
    assert "optimiser.method" in err.value.problems[0] and "turbo-qei" in err.value.problems[0]


def test_every_method_names_a_proposer_or_an_agent_that_exists():
    for spec in METHODS:
        if spec.family in ("sobol", "bots"):
            assert isinstance(get_strategy(spec.proposer), BOStrategy) and spec.agent is None, spec
        elif spec.family == "rl":
            assert spec.agent in AGENTS and spec.proposer is None and not spec.real_study, spec
            assert hasattr(StudyConfig().baselines, spec.agent)  # its hyperparameters live in the config
        else:
            assert spec.proposer is None and spec.agent is None and spec.prior_mode in ("fixed", "update")
    assert set(method_names("ts")) == {"ts-fixed", "ts-update"}
    assert all(get_method(m).trust_region for m in method_names() if m.startswith("turbo"))
    assert get_method("bots-budget").trust_region  # budget-aware BOTS works inside a TuRBO trust region too
    assert not any(get_method(m).trust_region for m in method_names() if not m.startswith(("turbo", "bots-")))


def test_cli_choices_read_the_registry():
    run = build_parser()._subparsers._group_actions[0].choices["run"]
    method = next(a for a in run._actions if a.dest == "method")
    assert tuple(method.choices) == METHOD_NAMES
    assert all(spec.name in method.help for spec in METHODS)


def test_app_reads_the_registry(monkeypatch, tmp_path):
    from app_testing import new_app

    at = new_app(monkeypatch, tmp_path)
    assert tuple(at.selectbox(key="cfg.optimiser.method").options) == tuple(m.display for m in METHODS)
    at.switch_page("views/compare.py").run()
    assert tuple(at.multiselect(key="cmp.methods").options) == tuple(m.display for m in METHODS)
    at.switch_page("views/method.py").run()
    text = " ".join(m.value for m in at.markdown) + " ".join(str(t.value) for t in at.table)
    assert all(m.label in text for m in METHODS)


# ----------------------------------------------------------------------------- the layers
def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every ``bots_engine`` module ``path`` imports, at module level or inside functions, resolved."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "bots_engine"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "bots_engine":
                continue
            out.add(target)
            for alias in node.names:  # ``from . import storage`` imports a module
                if (ROOT / Path(*(target + "." + alias.name).split("."))).with_suffix(".py").exists() or \
                        (ROOT / Path(*(target + "." + alias.name).split(".")) / "__init__.py").exists():
                    out.add(f"{target}.{alias.name}")
    return out


def _engine_modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ENGINE.rglob("*.py"))}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_package_has_a_layer():
    packages = {_top(m) for m in _engine_modules()} - {""}
    assert packages <= set(LAYER_OF), packages - set(LAYER_OF)


def test_imports_only_go_down_the_layers():
    upward = []
    for module, path in _engine_modules().items():
        here = _top(module)
        if not here:
            continue
        for target in _imports(path):
            there = _top(target)
            if there and there != here and LAYER_OF[there] >= LAYER_OF[here]:
                upward.append(f"{module} imports {target} ({there} is not below {here})")
    assert not upward, "\n".join(upward)


def test_no_import_cycles():
    modules = _engine_modules()
    graph = {m: {t for t in _imports(p) if t in modules and t != m} for m, p in modules.items()}
    # a package's __init__ re-exporting its own modules is not a cycle of the modules themselves
    for m in graph:
        graph[m] = {t for t in graph[m] if not (modules[t].name == "__init__.py" and m.startswith(t + "."))}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_engine_never_imports_the_ui():
    for module, path in _engine_modules().items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not any(n.split(".")[0] in ("streamlit", "app") for n in names), module


def test_every_module_says_what_it_is_for():
    for module, path in _engine_modules().items():
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
        assert doc and len(doc) > 40, f"{module} has no opening docstring naming its job"


def test_the_layer_test_sees_upward_and_cyclic_imports(tmp_path):
    """The walker itself: relative and function-level imports are found and resolved."""
    found = _imports(ENGINE / "simulation" / "stepper.py")
    assert {"bots_engine.baselines.rl_study", "bots_engine.study.core", "bots_engine.methods"} <= found
    found = _imports(ENGINE / "export" / "views.py")  # imports inside functions count too
    assert "bots_engine.storage.store" in found
